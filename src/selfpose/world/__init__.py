"""The simulated Panda cell behind the robot interfaces (PyBullet, DIRECT mode).

World-internal: the pipeline sees this package only through
:mod:`selfpose.interfaces` (and may catch :class:`selfpose.world.errors.WorldError`).
A harness builds a cell with :func:`make_world`, gives the pipeline
``world.robot``, ``world.camera`` and ``world.workspace``, and keeps
``world.oracle`` (ground truth) for evaluation. Settings:
:mod:`selfpose.world.config`.

Heavy parts (PyBullet) load on first use of :func:`make_world`, so importing
the errors or the config stays cheap.
"""

from __future__ import annotations

from selfpose.world.config import (
    BinConfig,
    CameraConfig,
    LightConfig,
    PhysicsConfig,
    RobotConfig,
    RobotImperfections,
    SensorConfig,
    TableConfig,
    WorkspaceConfig,
    WorldConfig,
    noiseless,
)
from selfpose.world.errors import UnknownObject, UnreachablePose, WorkspaceFull, WorldError

__all__ = [
    "BinConfig",
    "CameraConfig",
    "LightConfig",
    "PhysicsConfig",
    "RobotConfig",
    "RobotImperfections",
    "SensorConfig",
    "SimWorld",
    "TableConfig",
    "UnknownObject",
    "UnreachablePose",
    "WorkspaceConfig",
    "WorkspaceFull",
    "WorldConfig",
    "WorldError",
    "make_world",
    "noiseless",
    "run_tour",
    "snapshot",
]


def __getattr__(name: str):
    if name in ("make_world", "SimWorld"):
        from selfpose.world import factory

        return getattr(factory, name)
    if name in ("snapshot", "run_tour"):
        from selfpose.world import tour

        return getattr(tour, name)
    raise AttributeError(f"module 'selfpose.world' has no attribute {name!r}")
