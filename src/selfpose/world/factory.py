"""Building a simulated cell: :func:`make_world` hands out the robot-side interfaces and, apart, the oracle.

Typical use in a harness (an experiment script, an evaluation)::

    world = make_world(WorldConfig(), Catalog())
    run_pipeline(world.robot, world.camera, world.workspace)   # the pipeline sees only these
    score(world.oracle, ...)                                   # evaluation sees the truth
    world.close()

Pass the pipeline the three interface objects, never the :class:`SimWorld`
(it carries the oracle).
"""

from __future__ import annotations

import os
from dataclasses import dataclass, field

from selfpose.world.assets import WorldAssets
from selfpose.world.camera import SimCamera
from selfpose.world.config import WorldConfig
from selfpose.world.oracle import Oracle
from selfpose.world.robot import SimRobot
from selfpose.world.scene import Scene
from selfpose.world.workspace import SimWorkspace


@dataclass
class SimWorld:
    """One simulated Panda cell: ``robot``, ``camera``, ``workspace`` for the pipeline, ``oracle`` for evaluation."""

    robot: SimRobot
    camera: SimCamera
    workspace: SimWorkspace
    oracle: Oracle
    config: WorldConfig
    _scene: Scene = field(repr=False)

    @property
    def time(self) -> float:
        """Seconds of simulated time since the world was made."""
        return self._scene.time

    def close(self) -> None:
        """Disconnect the physics clients; the world is unusable afterwards."""
        self._scene.close()
        self.robot._model.close()

    def __enter__(self) -> SimWorld:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def make_world(config: WorldConfig | None = None, catalog=None,
               cache_dir: str | os.PathLike | None = None) -> SimWorld:
    """Build a cell with an empty table and the arm at its start pose.

    Args:
        config: world settings (default :class:`WorldConfig`).
        catalog: where object models come from: anything with ``get(name)``,
            ``names()`` and ``in`` (default: :class:`selfpose.objects.catalog.Catalog` on ``cache_dir``).
        cache_dir: cache root for the world's PyBullet assets (default: the selfpose cache).
    """
    config = config or WorldConfig()
    if catalog is None:
        from selfpose.objects.catalog import Catalog

        catalog = Catalog(cache_dir)
    scene = Scene(config, WorldAssets(cache_dir))
    robot = SimRobot(scene, config)
    camera = SimCamera(scene, robot, config)
    workspace = SimWorkspace(scene, catalog, config)
    oracle = Oracle(scene, camera, robot)
    return SimWorld(robot=robot, camera=camera, workspace=workspace, oracle=oracle, config=config, _scene=scene)
