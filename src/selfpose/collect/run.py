"""One collection run in a cell: the initializer, the interactor and the collector built in one place.

The command line (``selfpose collect``) and the main job both collect through
:func:`collect_in_cell`; the main job hands in its frame hook (evaluation's
truth recording), the loop itself never sees the world's truth.
"""

from __future__ import annotations

import os
from collections.abc import Iterator, Sequence
from contextlib import contextmanager

from selfpose.collect.interaction import Interactor
from selfpose.collect.loop import Collector, CollectSettings, CollectSummary, FrameHook
from selfpose.estimation.initialization import PoseInitializer
from selfpose.interfaces import Camera, Robot, Workspace


def collect_in_cell(robot: Robot, camera: Camera, workspace: Workspace, perception, settings: CollectSettings, out: str | os.PathLike,
                    objects: Sequence[str], *, renderer=None, cache_dir=None, on_frame: FrameHook | None = None,
                    per_frame_out: str | os.PathLike | None = None, progress: bool = True) -> CollectSummary:
    """Collect ``settings.scenes`` scenes of ``objects`` with ``perception``'s networks into the BOP dataset ``out`` (resuming it).

    The robot interacts between scenes unless ``settings.interaction`` is ``"none"``;
    ``on_frame`` and ``per_frame_out`` are :meth:`Collector.run`'s and the Collector's.
    """
    with cell_collector(robot, camera, workspace, perception, settings, renderer=renderer, cache_dir=cache_dir, on_frame=on_frame) as collector:
        return collector.run(out, list(objects), progress=progress, per_frame_out=per_frame_out)


@contextmanager
def cell_collector(robot: Robot, camera: Camera, workspace: Workspace, perception, settings: CollectSettings, *, renderer=None, cache_dir=None,
                   on_frame: FrameHook | None = None) -> Iterator[Collector]:
    """The collector of one cell: ``perception``'s initializer, the interactor (unless ``settings.interaction`` is ``"none"``), the loop."""
    with PoseInitializer(perception, renderer=renderer, cache_dir=cache_dir) as init:
        interactor = Interactor(robot, camera, workspace, perception.models, cache_dir=cache_dir) if settings.interaction != "none" else None
        yield Collector(robot, camera, workspace, init, interactor, settings, on_frame=on_frame)
