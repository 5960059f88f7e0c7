"""``selfpose learn NAME``: the robot teaches its networks the look of an object added to the catalog (the paper's loop, for one object).

An object added with ``selfpose objects add`` is known by its auto-encoder only
(:attr:`~selfpose.train.registry.ModelSet.unsegmented`): the initializer finds
it from depth and the gate and scene fusion accept it on its shape. This job
makes it a class of its own, in resumable stages recorded in ``<out>/run.json``:

1. ``heldout``: the evaluation's held-out scenes, each holding the object (the harness's);
2. ``collect``: the robot collects scenes of the object alone, then beside the
   objects the set already segments (every clutter setup holds it:
   :class:`~selfpose.collect.loop.Curriculum` ``focus``), with the set's networks;
3. ``finetune``: an object whose catalog look is one plain colour (an untextured
   import) first gets its look from the collected labels, one colour per vertex
   (:mod:`selfpose.train.look`; stored in the catalog beside the object), so that
   the synthetic half of each batch shows it as the robot sees it; then the
   segmentation network gets a class for the object, starting from the set's
   weights, and the object's auto-encoder is fine-tuned on its real RoIs
   (:func:`~selfpose.train.finetune.learn_object`); registered as
   ``<set>-learned`` with the set as its parent and the look it learned;
4. ``evaluate`` and ``report``: the harness scores both sets on the held-out
   scenes (the new object's F1 and ADD-S AUC, the known objects' F1, before and after).

The cell and the scoring come from a harness (:class:`selfpose.evaluate.learn.SimulatedLearn`
in simulation); this module never sees the world's truth.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import dataclass, field, replace
from pathlib import Path
from typing import Protocol

from selfpose.evaluate.heldout import HeldoutSettings
from selfpose.pipeline.job import Cell, RunState, Step
from selfpose.train.profiles import Profile


@dataclass(frozen=True)
class LearnSettings:
    """The sizes of one ``selfpose learn`` (the defaults: the quick profile's, measured in the README)."""

    single_scenes: int = 2  # scenes of the object alone
    clutter_scenes: int = 2  # then scenes beside the objects the set segments
    clutter_objects: int = 3  # objects in a clutter setup, the new one included
    frame_step_deg: float = 10.0
    heldout: HeldoutSettings = field(default_factory=lambda: HeldoutSettings(scenes=6, objects_per_scene=3, views_per_scene=4, seed=200_000))
    pose_images: int | None = 12  # held-out images the new object's pose is scored on (None: all)
    replay_share: float = 0.5  # of fine-tuning's collected images, the share from the scenes the set learnt from (the known objects' real look; 0: none)
    learn_look: bool = True  # a plain catalog look (an untextured import) is replaced by one learned from the labels before fine-tuning
    seed: int = 0

    def __post_init__(self) -> None:
        if self.single_scenes < 0 or self.clutter_scenes < 0 or self.single_scenes + self.clutter_scenes < 1:
            raise ValueError("learn needs at least one scene to collect (single_scenes + clutter_scenes >= 1)")
        if not 0.0 <= self.replay_share < 1.0:
            raise ValueError(f"replay_share must be in [0, 1), got {self.replay_share}")
        if self.clutter_objects < 1:
            raise ValueError(f"clutter_objects must be at least 1, got {self.clutter_objects}")


class LearnHarness(Protocol):
    """What runs ``learn`` around the loop: the cell it collects in, the held-out scenes, and the scoring stages."""

    def cell(self, seed: int) -> AbstractContextManager[Cell]:
        """The cell the robot collects in (world seed ``seed``), open while it collects."""

    def heldout(self) -> None:
        """Make the held-out scenes."""

    def evaluate(self) -> None:
        """Score the set before and after on the held-out scenes."""

    def report(self) -> None:
        """Write the report."""


class LearnJob:
    """One ``selfpose learn`` of object ``name`` into ``out``; :meth:`run` does (or resumes) every stage.

    ``parent``: the registered set that knows ``name`` by auto-encoder only (default:
    the profile's newest). ``harness``: called with the job, gives its :class:`LearnHarness`.
    ValueError (one line) for an object the set does not know that way.
    """

    def __init__(self, out: str | Path, harness: Callable[[LearnJob], LearnHarness], name: str, profile: Profile, *, parent: str | None = None,
                 settings: LearnSettings = LearnSettings(), cache_dir=None, say: Callable[[str], None] = print, progress: bool = True):
        from selfpose.objects.catalog import Catalog
        from selfpose.train.perception import resolve_set

        self.out = Path(out)
        self.name, self.profile, self.settings = name, profile, settings
        self.cache_dir, self.say, self.progress = cache_dir, say, progress
        self.catalog = Catalog(cache_dir)
        state = self.out / "run.json"
        self.parent = resolve_set(profile, parent or (_recorded_parent(state) if state.is_file() else None), self.catalog, cache_dir)
        if self.parent.profile != profile.name:
            raise ValueError(f"model set {self.parent.name} belongs to the {self.parent.profile} profile, not {profile.name}")
        missing = [p for p in [self.parent.segmentation, *self.parent.autoencoders.values()] if not Path(p).is_file()]
        if missing:
            raise ValueError(f"model set {self.parent.name} names checkpoint {missing[0]}, which does not exist")
        if name not in self.parent.unsegmented:
            how = "segments it already" if name in self.parent.segmented else "does not know it (add it first: `selfpose objects add MESH --name NAME`)"
            raise ValueError(f"model set {self.parent.name} {how}")
        self.out.mkdir(parents=True, exist_ok=True)
        self.state = RunState.open(self.out, profile.name, _Recorded(name, self.parent.name, settings))
        self._perception: dict[str, object] = {}
        self.harness = harness(self)

    # -- paths and sets ----------------------------------------------------------------------

    @property
    def data_root(self) -> Path:
        return self.out / "data"

    @property
    def heldout_root(self) -> Path:
        return self.out / "heldout"

    @property
    def learned_name(self) -> str:
        return f"{self.parent.name}-learned"

    @property
    def known(self) -> list[str]:
        """The objects the set segments, which the clutter scenes put beside the new one."""
        return [n for n in self.parent.segmented if n != self.name]

    def perception(self, name: str):
        """The loaded networks of a registered set (kept: loading builds codebooks once)."""
        from selfpose.train.perception import load_set
        from selfpose.train.registry import get_set

        if name not in self._perception:
            self._perception[name] = load_set(get_set(name, self.cache_dir), self.catalog, cache_dir=self.cache_dir, progress=self.progress)
        return self._perception[name]

    # -- stages --------------------------------------------------------------------------------

    def steps(self) -> list[Step]:
        s, h = self.settings, self.harness
        return [
            ("heldout", f"held-out scenes with {self.name} ({s.heldout.scenes} scenes × {s.heldout.views_per_scene} views)", h.heldout),
            ("collect", f"the robot labels {s.single_scenes} scenes of {self.name} alone and {s.clutter_scenes} beside the known objects", self._collect),
            ("finetune", f"a segmentation class for {self.name} from {self.parent.name}'s weights, its auto-encoder on its real RoIs", self._finetune),
            ("evaluate", f"{self.name}'s F1 and ADD-S AUC, the known objects' F1, before and after", h.evaluate),
            ("report", "the report", h.report),
        ]

    def run(self) -> Path:
        """Every stage not done yet, in order; the report's path."""
        for name, title, work in self.steps():
            if self.state.done(name):
                self.say(f"[{name}] done before ({self.state.stages[name]:.0f} s)")
                continue
            self.say(f"[{name}] {title}")
            t0 = time.perf_counter()
            work()
            self.state.finish(name, time.perf_counter() - t0)
            self.say(f"[{name}] {self.state.stages[name]:.0f} s")
        return self.out / "report" / "report.html"

    def _collect(self) -> None:
        from selfpose.collect.loop import CollectSettings, Curriculum
        from selfpose.collect.run import collect_in_cell
        from selfpose.collect.waypoints import DEFAULT_POLICY

        s = self.settings
        names = [*self.known, self.name]
        settings = CollectSettings(scenes=s.single_scenes + s.clutter_scenes,
                                   curriculum=Curriculum(single_object_scenes=s.single_scenes, clutter_objects=s.clutter_objects, focus=self.name),
                                   policy=replace(DEFAULT_POLICY, frame_step_deg=s.frame_step_deg), seed=s.seed + 5000)
        with self.harness.cell(settings.seed) as cell:
            summary = collect_in_cell(cell.robot, cell.camera, cell.workspace, self.perception(self.parent.name), settings, self.data_root, names,
                                      cache_dir=self.cache_dir, on_frame=cell.on_frame, progress=self.progress)
        self.say(f"    {summary.scenes} scenes, {summary.images} images, {summary.instances.get(self.name, 0)} instances of {self.name}, "
                 f"{sum(summary.instances.values())} in all")

    def _finetune(self) -> None:
        from selfpose.data.bop import dataset_scenes, dataset_stats
        from selfpose.objects.model import is_plain
        from selfpose.train.finetune import learn_object
        from selfpose.train.perception import set_models

        scenes = dataset_scenes(self.data_root) if (self.data_root / "objects.json").is_file() else []
        if not scenes or dataset_stats(self.data_root).instances_per_object.get(self.name, 0) == 0:
            raise ValueError(f"the robot labelled no image of {self.name} in {self.data_root}: nothing to learn its look from")
        models = set_models(self.parent, self.catalog)
        look = None
        if self.settings.learn_look and is_plain(models[self.name].catalog):
            look = self._learn_look(models[self.name], scenes)
            models[self.name] = self.catalog.get(self.name, look=look[0])
        learn_object(self.parent, self.profile, models, scenes, self.learned_name, self.name, cache_dir=self.cache_dir, progress=self.progress,
                     replay_share=self.settings.replay_share, look=look)

    def _learn_look(self, model, scenes: list[Path]) -> tuple[str, dict]:
        """The catalog look of ``model`` learned from its labels in ``scenes``: (id, what it came from)."""
        from selfpose.render.renderer import Renderer
        from selfpose.train.look import learn_look

        with Renderer() as renderer:
            look = learn_look(model, scenes, renderer)
        about = look.about()
        look_id = self.catalog.add_look(self.name, look.vertex_colors, about)
        self.say(f"    its look from {look.labels} labels ({look.seen:.0%} of its vertices seen): catalog look {look_id}")
        return look_id, about


@dataclass(frozen=True)
class _Recorded:
    """What ``run.json`` records of a learn job, so that a resumed one is the same job."""

    object: str
    parent: str
    learn: LearnSettings


def _recorded_parent(state: Path) -> str | None:
    import json

    try:
        return json.loads(state.read_text())["settings"]["parent"]
    except (OSError, ValueError, KeyError, TypeError):
        return None
