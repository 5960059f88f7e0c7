"""The main job, ``selfpose run``: from an empty cache to the before/after report, in resumable stages.

Stages, in order (each recorded in ``<out>/run.json`` when done, with its time;
a new run with the same ``--out`` skips finished stages and resumes the one it
stopped in, whose own work is cached or resumable too):

1. ``catalog``: the object models;
2. ``synthetic``: segmentation, auto-encoders and codebooks trained on synthetic
   images only, registered as ``<profile>-synthetic``;
3. ``heldout``: the held-out scenes (the evaluation's; never trained on). Where this
   stage follows, ``synthetic`` hands them to its training pool as the last job
   (:meth:`Harness.heldout_job`), on the core its last auto-encoder leaves idle, and
   this stage finds them made;
4. per round ``r``: ``collect-r`` (the robot labels scenes with the newest
   networks), ``finetune-r`` (from the synthetic weights on every round's data
   so far, registered as ``<profile>-r<r>``), ``evaluate-r`` (the evaluation's
   scores on the held-out scenes);
5. ``splits``: fine-tuning on shares of the real data (Table I's columns), and
   ``ablation``: the segmentation network on the same frames labelled each alone (the loop before fusion; Table I's column);
6. the evaluation's experiments, then ``report``.

This module runs the loop's own stages (training, collection, fine-tuning).
The cell the robot collects in and the stages that score against the world's
truth come from a :class:`Harness` handed in
(:class:`selfpose.evaluate.job.SimulatedRun`: the simulated world, whose truth
only its frame hook and its scoring stages read). The pipeline never sees it.
"""

from __future__ import annotations

import json
import math
import time
from collections.abc import Callable
from contextlib import AbstractContextManager
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path
from typing import Protocol

import numpy as np

from selfpose.cache import atomic_write_bytes
from selfpose.collect.loop import FrameHook
from selfpose.evaluate.heldout import HeldoutSettings
from selfpose.interfaces import Camera, Robot, Workspace
from selfpose.train.profiles import Profile
from selfpose.train.side_by_side import TrainJob

RUN_FILE = "run.json"
BASE_STAGES = ("catalog", "synthetic", "heldout")
ROUND_STAGES = ("collect", "finetune", "evaluate")

Step = tuple[str, str, Callable[[], None]]  # (stage name, title, work)
ABLATION_EXPERIMENT = "Table I: the per-frame ablation (the loop before scene fusion)"



@dataclass(frozen=True)
class RunSettings:
    """The main job's sizes (one per profile, :func:`run_settings`)."""

    rounds: int = 1
    scenes_per_round: int = 8
    frame_step_deg: float = 10.0
    shares: tuple[float, ...] = (0.2, 0.4, 0.6, 0.8, 1.0)  # Table I's columns; 1.0 is the last round's set
    heldout: HeldoutSettings = HeldoutSettings()
    pose_images: int | None = None  # held-out images the pose figure initializes on, spread over the scenes (None: all)
    particle_counts: tuple[int, ...] = (25, 50, 100, 200)  # the pose figure's particle axis (on the last round's networks)
    grasp_scenes: int = 6
    grasp_objects: int = 5
    seed: int = 0


def run_settings(profile: str) -> RunSettings:
    """``quick``: every stage, shortened to fit 45 min on 2 cores; ``paper``: the paper's sizes."""
    if profile == "quick":
        # Shortened to fit 45 min (docs/selfsupervision.md): one round of 7 scenes, Table I at synthetic and +100% only,
        # the pose figure on 8 held-out images and at 25 and 100 particles, one grasping scene. Table I is scored on
        # 144 held-out images (36 scenes × 4 views; on 16 images a 0.03 F1 change could not be told from noise): its
        # intervals resample scenes, and on 12 scenes the metal can's +0.044 had ±0.071, ±0.041 expected on 36.
        return RunSettings(rounds=1, scenes_per_round=7, shares=(1.0,), heldout=HeldoutSettings(scenes=36, views_per_scene=4),
                           pose_images=8, particle_counts=(25, 100), grasp_scenes=1, grasp_objects=5)
    return RunSettings(rounds=3, scenes_per_round=60, heldout=HeldoutSettings(scenes=30, objects_per_scene=5, views_per_scene=8))


# -- the record of stages ----------------------------------------------------------------------------

@dataclass
class RunState:
    """``<out>/run.json``: the profile, the settings and every finished stage with its seconds."""

    path: Path
    profile: str
    settings: dict
    stages: dict[str, float] = field(default_factory=dict)
    started: float = field(default_factory=time.time)

    @classmethod
    def open(cls, out: Path, profile: str, settings: RunSettings) -> RunState:
        path = Path(out) / RUN_FILE
        want = json.loads(json.dumps(asdict(settings)))
        if path.is_file():
            raw = json.loads(path.read_text())
            if raw.get("profile") != profile or raw.get("settings") != want:
                raise ValueError(f"{out} holds a run of another profile or other settings; choose another --out or delete it")
            return cls(path, profile, want, dict(raw.get("stages", {})), float(raw.get("started", time.time())))
        state = cls(path, profile, want)
        state.save()
        return state

    def save(self) -> None:
        atomic_write_bytes(self.path, json.dumps({"profile": self.profile, "settings": self.settings, "stages": self.stages,
                                                  "started": self.started}, indent=1).encode())

    def done(self, stage: str) -> bool:
        return stage in self.stages

    def finish(self, stage: str, seconds: float) -> None:
        self.stages[stage] = round(float(seconds), 1)
        self.save()


# -- what the job is handed: a cell to collect in, and the stages that score ---------------------------

@dataclass
class Cell:
    """A robot cell for one collection round: its interfaces, and the harness's frame hook (its truth recording; None: none)."""

    robot: Robot
    camera: Camera
    workspace: Workspace
    on_frame: FrameHook | None = None


class Harness(Protocol):
    """What runs the job around the loop: the cell it collects in and the stages that score its networks."""

    def cell(self, seed: int, round_index: int) -> AbstractContextManager[Cell]:
        """The cell of collection round ``round_index`` (world seed ``seed``), open while the round collects."""

    def heldout(self) -> None:
        """Make the held-out scenes."""

    def heldout_job(self) -> TrainJob | None:
        """The held-out scenes as a job for the synthetic networks' training pool (None: made in their own stage only)."""

    def evaluate_round(self, r: int) -> None:
        """Score round ``r``'s networks (and the synthetic ones, once)."""

    def experiments(self) -> list[Step]:
        """The experiments' stages, in order, ending with the report."""

    def parallel_cells(self, seed: int, round_index: int, settings, model_set: str) -> ParallelCells:
        """For ``workers``: what each Ray worker opens its cell of round ``round_index`` from, and how its side files join the round."""


@dataclass
class ParallelCells:
    """A round's collection over many cells: the picklable cell factory, the per-scene merge hook, and what runs once all scenes are in."""

    open_cell: Callable
    on_merged: Callable | None = None
    finish: Callable[[], None] | None = None


class MainJob:
    """One run of the main job into ``out``; :meth:`run` does (or resumes) every stage.

    ``harness``: called with the job, gives its :class:`Harness` (the cell, the scoring stages).
    """

    def __init__(self, out: str | Path, harness: Callable[[MainJob], Harness], profile: str | Profile = "quick", *,
                 settings: RunSettings | None = None, cache_dir=None, say: Callable[[str], None] = print, progress: bool = True,
                 stop_after: str | None = None, workers: int | None = None, train_workers: int | None = None):
        from selfpose.objects.catalog import Catalog
        from selfpose.train.profiles import get_profile

        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.profile = get_profile(profile) if isinstance(profile, str) else profile
        self.settings = settings or run_settings(self.profile.name)
        self.cache_dir = cache_dir
        self.say = say
        self.progress = progress
        self.stop_after = stop_after  # a stage name: stop once it is done (tests of resuming)
        self.workers = workers  # collection over this many cells on Ray (None: in this process)
        self.train_workers = train_workers  # networks trained side by side in this many processes (None: one per core; selfpose.train.side_by_side)
        self.state = RunState.open(self.out, self.profile.name, self.settings)
        self.catalog = Catalog(cache_dir)
        self._perception: dict[str, object] = {}
        self._planned: set[str] = set()  # the stages this run() goes through (the last fine-tuning trains the ablation's network beside its own)
        self.harness = harness(self)

    # -- paths and sets ----------------------------------------------------------------------

    @property
    def heldout_root(self) -> Path:
        return self.out / "heldout"

    def round_root(self, r: int) -> Path:
        return self.out / "data" / f"round{r}"

    def round_set_name(self, r: int) -> str:
        return f"{self.profile.name}-r{r}"

    def ablation_root(self, r: int) -> Path:
        """The same frames of round ``r`` labelled as the loop before scene fusion did (each frame alone)."""
        return self.out / "data" / f"round{r}-per-frame"

    @property
    def ablation_set_name(self) -> str:
        return f"{self.profile.name}-r{self.settings.rounds}-per-frame"

    def train_scenes(self, share: float, rounds: int | None = None) -> list[Path]:
        """The first ⌈share · n⌉ of every round's collected scenes (up to ``rounds``) in a fixed shuffled order."""
        from selfpose.data.bop import dataset_scenes

        scenes = [s for r in range(1, (rounds or self.settings.rounds) + 1) if (self.round_root(r) / "objects.json").is_file()
                  for s in dataset_scenes(self.round_root(r))]
        order = np.random.default_rng(self.settings.seed).permutation(len(scenes))
        return [scenes[i] for i in sorted(order[: math.ceil(share * len(scenes))])]

    def share_sets(self) -> dict[float, str]:
        """Table I's columns: share of the real data → the set fine-tuned on it (0: the synthetic networks; 1: the last round's)."""
        out = {0.0: f"{self.profile.name}-synthetic"}
        for share in self.settings.shares:
            out[float(share)] = self.round_set_name(self.settings.rounds) if share >= 1.0 else f"{self.profile.name}-real{round(100 * share)}"
        return out

    def perception(self, name: str):
        """The loaded networks of a registered set (kept: loading builds codebooks once)."""
        from selfpose.train.perception import load_set
        from selfpose.train.registry import get_set

        if name not in self._perception:
            self._perception[name] = load_set(get_set(name, self.cache_dir), self.catalog, cache_dir=self.cache_dir, progress=self.progress)
        return self._perception[name]

    # -- stages --------------------------------------------------------------------------------

    def stage(self, name: str, title: str, work: Callable[[], None]) -> bool:
        """Run ``work`` unless ``name`` is done; True when the job should stop here (``stop_after``)."""
        if self.state.done(name):
            self.say(f"[{name}] done before ({self.state.stages[name]:.0f} s)")
        else:
            self.say(f"[{name}] {title}")
            t0 = time.perf_counter()
            work()
            self.state.finish(name, time.perf_counter() - t0)
            self.say(f"[{name}] {self.state.stages[name]:.0f} s")
        return self.stop_after == name

    def steps(self) -> list[Step]:
        """(name, title, work) of every stage, in order."""
        s, h = self.settings, self.harness
        steps: list[Step] = [
            ("catalog", "object catalog", self._catalog),
            ("synthetic", f"perception networks of the {self.profile.name} profile, synthetic images only", self._synthetic),
            ("heldout", f"held-out scenes ({s.heldout.scenes} scenes × {s.heldout.views_per_scene} views)", h.heldout),
        ]
        for r in range(1, s.rounds + 1):
            steps += [
                (f"collect-{r}", f"round {r}: the robot labels {s.scenes_per_round} scenes with {self.newest_name(r - 1)}", lambda r=r: self._collect(r)),
                (f"finetune-{r}", f"round {r}: fine-tuning from the synthetic networks on every round's data so far", lambda r=r: self._finetune(r)),
                (f"evaluate-{r}", f"round {r}: held-out F1 and ADD-S AUC", lambda r=r: h.evaluate_round(r)),
            ]
        steps += [
            ("splits", f"fine-tuning on {', '.join(f'{round(100 * x)}%' for x in s.shares)} of the real data", self._splits),
            ("ablation", "the ablation of scene fusion: the segmentation network fine-tuned on the same frames labelled each alone", self._ablation),
        ]
        return steps + h.experiments()

    @property
    def experiments(self) -> list[str]:
        """The names of the harness's experiments (the report excluded)."""
        return [name for name, _, _ in self.harness.experiments() if name != "report"]

    def run(self, only: Callable[[str], bool] | None = None) -> Path | None:
        """Every stage in order (those ``only`` accepts); the report's path, None when stopped early or without a report."""
        self._planned = {name for name, _, _ in self.steps() if only is None or only(name)}
        for name, title, work in self.steps():
            if only is not None and not only(name):
                continue
            if self.stage(name, title, work):
                return None
        return self.out / "report" / "report.html" if self.state.done("report") else None

    def run_rounds(self) -> None:
        """``selfpose loop``: the networks, the held-out set and every round of collection and fine-tuning."""
        self.run(only=lambda n: n in BASE_STAGES or n.split("-")[0] in ROUND_STAGES)

    def run_experiment(self, experiment: str) -> None:
        """One experiment with what it needs before it (the rounds, and the splits for Table I and the pose figure)."""
        if experiment not in self.experiments:
            raise ValueError(f"unknown experiment {experiment!r}; choose one of {', '.join(self.experiments)}")
        needs = {"splits", "ablation"} if experiment == "table1" else {"splits"} if experiment == "poses" else set()
        self.run(only=lambda n: n in BASE_STAGES or n.split("-")[0] in ROUND_STAGES or n in needs or n == experiment)

    def newest_name(self, r: int) -> str:
        """The set round ``r`` ends with (0: the synthetic networks)."""
        return self.round_set_name(r) if r > 0 else f"{self.profile.name}-synthetic"

    def _catalog(self) -> None:
        from selfpose.render.contact_sheet import catalog_sheet, save_png

        models = [self.catalog.get(n) for n in self.profile.objects]
        (self.out / "catalog").mkdir(exist_ok=True)
        save_png(catalog_sheet(models, progress=self.progress), self.out / "catalog" / "models.png")
        save_png(catalog_sheet(models, material="physical", progress=self.progress), self.out / "catalog" / "physical.png")

    def _synthetic(self) -> None:
        from selfpose.train.perception import train_perception

        # the held-out scenes (one core's work in the world) are made in the same pool after the trainings, on the core
        # the last auto-encoder leaves idle (docs/scale.md); their own stage then finds them made
        job = self.harness.heldout_job() if "heldout" in self._planned and not self.state.done("heldout") else None
        train_perception(self.profile, self.catalog, cache_dir=self.cache_dir, progress=self.progress, workers=self.train_workers,
                         beside=[job] if job is not None else [])

    def _collect(self, r: int) -> None:
        from selfpose.collect.loop import CollectSettings, Curriculum
        from selfpose.collect.run import collect_in_cell
        from selfpose.collect.waypoints import DEFAULT_POLICY

        names = list(self.profile.objects)
        seed = self.settings.seed + 1000 * r
        settings = CollectSettings(scenes=self.settings.scenes_per_round, curriculum=Curriculum(single_object_scenes=len(names) if r == 1 else 0),
                                   policy=replace(DEFAULT_POLICY, frame_step_deg=self.settings.frame_step_deg), seed=seed)
        self.round_root(r).mkdir(parents=True, exist_ok=True)
        self.ablation_root(r).mkdir(parents=True, exist_ok=True)
        if self.workers:
            from selfpose.collect.parallel import collect_parallel

            cells = self.harness.parallel_cells(seed, r, settings, self.newest_name(r - 1))
            summary = collect_parallel(cells.open_cell, settings, self.round_root(r), names, {n: self.catalog.get(n) for n in names}, workers=self.workers,
                                       per_frame_out=self.ablation_root(r), on_merged=cells.on_merged, progress=self.progress)
            if cells.finish is not None:
                cells.finish()
            self.say(f"    {summary.scenes} scenes on {self.workers} cells, {summary.images} images, {sum(summary.instances.values())} instances, "
                     f"{summary.interventions} interventions")
            return
        perception = self.perception(self.newest_name(r - 1))
        with self.harness.cell(seed, r) as cell:
            summary = collect_in_cell(cell.robot, cell.camera, cell.workspace, perception, settings, self.round_root(r), names, cache_dir=self.cache_dir,
                                      on_frame=cell.on_frame, per_frame_out=self.ablation_root(r), progress=self.progress)
        self.say(f"    {summary.scenes} scenes, {summary.images} images, {sum(summary.instances.values())} instances, "
                 f"{summary.interventions} interventions")

    def _finetune(self, r: int) -> None:
        from selfpose.train.finetune import finetune_jobs, finetune_perception
        from selfpose.train.registry import get_set

        scenes = self.train_scenes(1.0, rounds=r)
        parent = get_set(f"{self.profile.name}-synthetic", self.cache_dir)
        models = {n: self.catalog.get(n) for n in self.profile.objects}
        beside = []
        if r == self.settings.rounds and "ablation" in self._planned and not self.state.done("ablation"):
            # the ablation's segmentation network trains in this pool (cached for its stage, which then only registers it):
            # alone, one network in one process, it kept the second core half idle (docs/scale.md)
            per_frame = self.ablation_scenes()
            beside = finetune_jobs(parent, self.profile, models, per_frame, cache_dir=self.cache_dir, autoencoders=False) if per_frame else []
        finetune_perception(parent, self.profile, models, scenes, self.round_set_name(r), cache_dir=self.cache_dir, progress=self.progress,
                            workers=self.train_workers, beside=beside)

    def _splits(self) -> None:
        from selfpose.train.finetune import finetune_perception
        from selfpose.train.registry import get_set

        parent = get_set(f"{self.profile.name}-synthetic", self.cache_dir)
        models = {n: self.catalog.get(n) for n in self.profile.objects}
        for share, name in self.share_sets().items():
            if 0 < share < 1:
                finetune_perception(parent, self.profile, models, self.train_scenes(share), name, cache_dir=self.cache_dir, progress=self.progress,
                                    workers=self.train_workers, experiment=f"Table I: {share:.0%} of the real data")

    def ablation_scenes(self) -> list[Path]:
        """Every round's scenes as the per-frame ablation labelled them."""
        from selfpose.data.bop import dataset_scenes

        return [p for r in range(1, self.settings.rounds + 1) if (self.ablation_root(r) / "objects.json").is_file() for p in dataset_scenes(self.ablation_root(r))]

    def _ablation(self) -> None:
        from selfpose.train.finetune import finetune_perception
        from selfpose.train.registry import get_set

        scenes = self.ablation_scenes()
        if not scenes:
            self.say("    no frame passed the gate for every object: nothing to fine-tune the ablation on")
            return
        parent = get_set(f"{self.profile.name}-synthetic", self.cache_dir)
        models = {n: self.catalog.get(n) for n in self.profile.objects}
        # Table I's column scores segmentation alone: the auto-encoders stay the synthetic set's (their fine-tuning would go unread)
        finetune_perception(parent, self.profile, models, scenes, self.ablation_set_name, cache_dir=self.cache_dir, progress=self.progress,
                            workers=self.train_workers, autoencoders=False, experiment=ABLATION_EXPERIMENT)
