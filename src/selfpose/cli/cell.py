"""A simulated cell that a parallel worker opens for itself (``selfpose collect --workers``, ``selfpose run --workers``).

The driver hands each Ray worker a :class:`SimulatedCell`, a small picklable
description; the worker builds everything heavy from it: its own world, renderer,
networks (the registered model set, loaded from the cache) and collector.
"""

from __future__ import annotations

from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from selfpose.collect.loop import CollectSettings, FrameHook
from selfpose.collect.parallel import WorkerCell
from selfpose.world.config import WorldConfig


@dataclass(frozen=True)
class SimulatedCell:
    """Opens worker ``k``'s cell: the world of ``world`` (the same configuration in every cell), the networks of ``model_set``."""

    model_set: str
    settings: CollectSettings
    world: WorldConfig
    cache: str | None = None

    def frame_hook(self, world, staging: Callable[[], Path]) -> FrameHook | None:
        """A harness's frame hook in the worker (``staging()``: the scene's staging folder); none here."""
        return None

    @contextmanager
    def __call__(self, worker: int) -> Iterator[WorkerCell]:
        from selfpose.collect.run import cell_collector
        from selfpose.objects.catalog import Catalog
        from selfpose.render.renderer import Renderer
        from selfpose.train.perception import load_set
        from selfpose.train.registry import get_set
        from selfpose.world.factory import make_world

        catalog = Catalog(self.cache)
        staging: list[Path | None] = [None]
        with Renderer() as renderer:
            perception = load_set(get_set(self.model_set, self.cache), catalog, cache_dir=self.cache, renderer=renderer)
            with make_world(self.world, catalog, self.cache) as world, \
                    cell_collector(world.robot, world.camera, world.workspace, perception, self.settings, renderer=renderer, cache_dir=self.cache,
                                   on_frame=self.frame_hook(world, lambda: staging[0])) as collector:
                yield WorkerCell(collector, begin_scene=lambda folder: staging.__setitem__(0, folder))
