"""The main job, ``selfpose run``: from an empty cache to the before/after report, in resumable stages.

Stages, in order (each recorded in ``<out>/run.json`` when done, with its time;
a new run with the same ``--out`` skips finished stages and resumes the one it
stopped in, whose own work is cached or resumable too):

1. ``catalog``: the object models;
2. ``synthetic``: segmentation, auto-encoders and codebooks trained on synthetic
   images only, registered as ``<profile>-synthetic``;
3. ``heldout``: the held-out scenes with the world's truth (never trained on);
4. per round ``r``: ``collect-r`` (the robot labels scenes with the newest
   networks), ``finetune-r`` (from the synthetic weights on every round's data
   so far, registered as ``<profile>-r<r>``), ``evaluate-r`` (F1 and ADD-S AUC
   on the held-out scenes);
5. ``splits``: fine-tuning on shares of the real data (Table I's columns);
6. ``table1``, ``poses``, ``grasping``, ``example``, ``labels``: the experiments;
7. ``report``: the HTML page and its markdown twin.

The pipeline never sees the truth: the oracle enters only the held-out set, the
collection's frame hook (to score the self-made labels) and the grasping judge.
"""

from __future__ import annotations

import json
import math
import os
import platform
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from pathlib import Path

import numpy as np

from selfpose.cache import atomic_write_bytes
from selfpose.evaluate.heldout import HeldoutSettings
from selfpose.evaluate.results import Plot, Section, Series, Table, write_section
from selfpose.train.profiles import Profile
from selfpose.world.config import WorldConfig

RUN_FILE = "run.json"
BASE_STAGES = ("catalog", "synthetic", "heldout")
ROUND_STAGES = ("collect", "finetune", "evaluate")
EXPERIMENTS = ("table1", "gap", "poses", "grasping", "example", "gallery", "labels")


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
        # 48 held-out images (12 scenes × 4 views): on 16, a 0.03 F1 change could not be told from noise.
        return RunSettings(rounds=1, scenes_per_round=7, shares=(1.0,), heldout=HeldoutSettings(scenes=12, views_per_scene=4),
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


def _trim_truth_log(log: Path, root: Path) -> None:
    """Keep the truth of the images of finished scenes only (a resumed collection drops the scene it was in)."""
    from selfpose.data.bop import dataset_stats

    if not log.is_file():
        return
    keep = dataset_stats(root).images if (root / "objects.json").is_file() else 0
    lines = log.read_text().splitlines()[:keep]
    atomic_write_bytes(log, "".join(line + "\n" for line in lines).encode())


class MainJob:
    """One run of the main job into ``out``; :meth:`run` does (or resumes) every stage."""

    def __init__(self, out: str | Path, profile: str | Profile = "quick", *, settings: RunSettings | None = None, cache_dir=None,
                 say: Callable[[str], None] = print, progress: bool = True, stop_after: str | None = None,
                 world_config: Callable[[int], WorldConfig] | None = None):
        from selfpose.objects.catalog import Catalog
        from selfpose.train.profiles import get_profile

        self.out = Path(out)
        self.out.mkdir(parents=True, exist_ok=True)
        self.profile = get_profile(profile) if isinstance(profile, str) else profile
        self.settings = settings or run_settings(self.profile.name)
        self.world_config = world_config or (lambda seed: WorldConfig(seed=seed))
        self.cache_dir = cache_dir
        self.say = say
        self.progress = progress
        self.stop_after = stop_after  # a stage name: stop once it is done (tests of resuming)
        self.state = RunState.open(self.out, self.profile.name, self.settings)
        self.catalog = Catalog(cache_dir)
        self._perception: dict[str, object] = {}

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

    def steps(self) -> list[tuple[str, str, Callable[[], None]]]:
        """(name, title, work) of every stage, in order."""
        s = self.settings
        steps: list[tuple[str, str, Callable[[], None]]] = [
            ("catalog", "object catalog", self._catalog),
            ("synthetic", f"perception networks of the {self.profile.name} profile, synthetic images only", self._synthetic),
            ("heldout", f"held-out scenes ({s.heldout.scenes} scenes × {s.heldout.views_per_scene} views, the world's truth)", self._heldout),
        ]
        for r in range(1, s.rounds + 1):
            steps += [
                (f"collect-{r}", f"round {r}: the robot labels {s.scenes_per_round} scenes with {self._newest_name(r - 1)}", lambda r=r: self._collect(r)),
                (f"finetune-{r}", f"round {r}: fine-tuning from the synthetic networks on every round's data so far", lambda r=r: self._finetune(r)),
                (f"evaluate-{r}", f"round {r}: held-out F1 and ADD-S AUC", lambda r=r: self._evaluate_round(r)),
            ]
        steps += [
            ("splits", f"fine-tuning on {', '.join(f'{round(100 * x)}%' for x in s.shares)} of the real data", self._splits),
            ("ablation", "the ablation of scene fusion: fine-tuning on the same frames labelled each alone", self._ablation),
            ("table1", "Table I: segmentation F1 per object", self._table1),
            ("gap", "the sim-to-real gap: synthetic test scenes against the cell", self._gap),
            ("poses", "the pose figure: ADD / ADD-S AUC against real data and particles", self._poses),
            ("grasping", f"Table II: grasping, {s.grasp_scenes} scene(s) of {s.grasp_objects} objects, before and after", self._grasping),
            ("example", "the example figure", self._example),
            ("gallery", "held-out frames with estimated poses, before and after", self._gallery),
            ("labels", "the self-made labels against the truth", self._labels),
            ("report", "the report", self._report),
        ]
        return steps

    def run(self, only: Callable[[str], bool] | None = None) -> Path | None:
        """Every stage in order (those ``only`` accepts); the report's path, None when stopped early or without a report."""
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
        if experiment not in EXPERIMENTS:
            raise ValueError(f"unknown experiment {experiment!r}; choose one of {', '.join(EXPERIMENTS)}")
        needs = {"splits", "ablation"} if experiment == "table1" else {"splits"} if experiment == "poses" else set()
        self.run(only=lambda n: n in BASE_STAGES or n.split("-")[0] in ROUND_STAGES or n in needs or n == experiment)

    def _newest_name(self, r: int) -> str:
        return self.round_set_name(r) if r > 0 else f"{self.profile.name}-synthetic"

    def _catalog(self) -> None:
        from selfpose.render.contact_sheet import catalog_sheet, save_png

        models = [self.catalog.get(n) for n in self.profile.objects]
        (self.out / "catalog").mkdir(exist_ok=True)
        save_png(catalog_sheet(models, progress=self.progress), self.out / "catalog" / "models.png")
        save_png(catalog_sheet(models, material="physical", progress=self.progress), self.out / "catalog" / "physical.png")

    def _synthetic(self) -> None:
        from selfpose.train.perception import train_perception

        train_perception(self.profile, self.catalog, cache_dir=self.cache_dir, progress=self.progress)

    def _heldout(self) -> None:
        from selfpose.evaluate.heldout import make_heldout

        make_heldout(self.heldout_root, list(self.profile.objects), self.catalog, self.settings.heldout, cache_dir=self.cache_dir,
                     progress=lambda m: self.say(f"    {m}"), world_config=self.world_config(0))

    def _collect(self, r: int) -> None:
        from selfpose.collect.loop import CollectSettings, Curriculum
        from selfpose.collect.run import collect_in_cell
        from selfpose.collect.waypoints import DEFAULT_POLICY
        from selfpose.world.factory import make_world

        perception = self.perception(self._newest_name(r - 1))
        names = list(self.profile.objects)
        seed = self.settings.seed + 1000 * r
        settings = CollectSettings(scenes=self.settings.scenes_per_round, curriculum=Curriculum(single_object_scenes=len(names) if r == 1 else 0),
                                   policy=replace(DEFAULT_POLICY, frame_step_deg=self.settings.frame_step_deg), seed=seed)
        truth_log, ablation_log = self.round_root(r) / "truth.jsonl", self.ablation_root(r) / "truth.jsonl"
        _trim_truth_log(truth_log, self.round_root(r))
        _trim_truth_log(ablation_log, self.ablation_root(r))
        with make_world(self.world_config(seed), self.catalog, self.cache_dir) as world:
            def on_frame(frame, tracked, saved) -> None:  # evaluation only: the loop never sees this
                if not (saved or tracked.all_accepted):
                    return
                truth = world.oracle.truth(frame)
                line = json.dumps({n: truth.T_cam_obj[i].tolist() for i, n in truth.names.items()}) + "\n"
                for log, kept in ((truth_log, saved), (ablation_log, tracked.all_accepted)):  # fused labels; the per-frame ablation's
                    if kept:
                        with log.open("a") as f:
                            f.write(line)

            self.round_root(r).mkdir(parents=True, exist_ok=True)
            self.ablation_root(r).mkdir(parents=True, exist_ok=True)
            summary = collect_in_cell(world.robot, world.camera, world.workspace, perception, settings, self.round_root(r), names, cache_dir=self.cache_dir,
                                      on_frame=on_frame, per_frame_out=self.ablation_root(r), progress=self.progress)
        self.say(f"    {summary.scenes} scenes, {summary.images} images, {sum(summary.instances.values())} instances, "
                 f"{summary.interventions} interventions")

    def _finetune(self, r: int) -> None:
        from selfpose.train.finetune import finetune_perception
        from selfpose.train.registry import get_set

        scenes = self.train_scenes(1.0, rounds=r)
        parent = get_set(f"{self.profile.name}-synthetic", self.cache_dir)
        models = {n: self.catalog.get(n) for n in self.profile.objects}
        finetune_perception(parent, self.profile, models, scenes, self.round_set_name(r), cache_dir=self.cache_dir, progress=self.progress)

    def _evaluate_round(self, r: int) -> None:
        from selfpose.evaluate.heldout import score_segmentation

        rows_path = self.out / "rounds.json"
        rounds = json.loads(rows_path.read_text()) if rows_path.is_file() else {}
        for label, name in ([("0", f"{self.profile.name}-synthetic")] if "0" not in rounds else []) + [(str(r), self.round_set_name(r))]:
            p = self.perception(name)
            seg = score_segmentation(p, self.heldout_root)
            rgbd = self.scores(name, rgbd=True)
            rounds[label] = {"models": name, "f1": seg.mean_f1(), "add_s_auc": rgbd.mean_auc("add_s_m"), "add_auc": rgbd.mean_auc("add_m"),
                             "images": len(self.train_scenes(1.0, rounds=int(label))) if label != "0" else 0}
            self.say(f"    {name}: F1 {rounds[label]['f1']:.3f}, ADD-S AUC {rounds[label]['add_s_auc']:.3f} (RGB-D + SDF)")
        atomic_write_bytes(rows_path, json.dumps(rounds, indent=1).encode())
        keys = sorted(rounds, key=int)
        write_section(self.out, Section(
            name="rounds", title="Rounds: collection and fine-tuning, scored on the held-out scenes", order=15,
            text=["Round 0 is the synthetic-only networks; round r fine-tunes them on every scene collected in rounds 1…r, "
                  "each round collecting with the newest networks. Pose: RGB-D filter with SDF refinement."],
            tables=[Table("Held-out scores per round", ["round", "networks", "training scenes", "F1 mean", "ADD AUC", "ADD-S AUC"],
                          [[int(k), rounds[k]["models"], rounds[k]["images"], rounds[k]["f1"], rounds[k]["add_auc"], rounds[k]["add_s_auc"]] for k in keys])],
            plots=[Plot("Held-out scores per round", "round", "score", [Series(m, [float(k) for k in keys], [rounds[k][key] for k in keys])
                                                                        for m, key in (("F1", "f1"), ("ADD-S AUC", "add_s_auc"))], y_range=(0.0, 1.0))],
            figures=rounds,
        ))

    def scores(self, name: str, rgbd: bool, particles: int | None = None):
        """Pose scores of a set on the held-out images (one filter), kept under ``<out>/scores/`` for the stages after."""
        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.heldout import PoseRecord, PoseScores, score_poses

        base = InitSettings()
        n = particles or base.filter.particles
        path = self.out / "scores" / f"{name}-{'rgbd' if rgbd else 'rgb'}-{n}.json"
        if path.is_file():
            return PoseScores([PoseRecord(**r) for r in json.loads(path.read_text())])
        settings = replace(base, filter=replace(base.filter, use_depth=rgbd, particles=n), refinement=True)
        scores = score_poses(self.perception(name), self.heldout_root, settings, cache_dir=self.cache_dir, limit=self.settings.pose_images)
        atomic_write_bytes(path, json.dumps([asdict(r) for r in scores.records]).encode())
        return scores

    def posecnn_scores(self, name: str):
        """PoseCNN's scores of a set on the held-out images (its rotation head made first if it has none), kept as :meth:`scores` keeps them."""
        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.experiments import posecnn_scores
        from selfpose.evaluate.heldout import PoseRecord, PoseScores
        from selfpose.train.registry import get_set
        from selfpose.train.rotation_head import load_set_rotation_head, set_rotation_head

        path = self.out / "scores" / f"{name}-posecnn.json"
        if path.is_file():
            return PoseScores([PoseRecord(**r) for r in json.loads(path.read_text())])
        perception = self.perception(name)
        model_set = set_rotation_head(get_set(name, self.cache_dir), self.profile, perception.models, cache_dir=self.cache_dir, progress=self.progress)
        scores = posecnn_scores(perception, load_set_rotation_head(model_set, perception), self.heldout_root, InitSettings(),
                                cache_dir=self.cache_dir, limit=self.settings.pose_images)
        atomic_write_bytes(path, json.dumps([asdict(r) for r in scores.records]).encode())
        return scores

    def _share_sets(self) -> dict[float, str]:
        out = {0.0: f"{self.profile.name}-synthetic"}
        for share in self.settings.shares:
            out[float(share)] = self.round_set_name(self.settings.rounds) if share >= 1.0 else f"{self.profile.name}-real{round(100 * share)}"
        return out

    def _splits(self) -> None:
        from selfpose.train.finetune import finetune_perception
        from selfpose.train.registry import get_set

        parent = get_set(f"{self.profile.name}-synthetic", self.cache_dir)
        models = {n: self.catalog.get(n) for n in self.profile.objects}
        for share, name in self._share_sets().items():
            if 0 < share < 1:
                finetune_perception(parent, self.profile, models, self.train_scenes(share), name, cache_dir=self.cache_dir, progress=self.progress)

    def _ablation(self) -> None:
        from selfpose.data.bop import dataset_scenes
        from selfpose.train.finetune import finetune_perception
        from selfpose.train.registry import get_set

        scenes = [p for r in range(1, self.settings.rounds + 1) if (self.ablation_root(r) / "objects.json").is_file() for p in dataset_scenes(self.ablation_root(r))]
        if not scenes:
            self.say("    no frame passed the gate for every object: nothing to fine-tune the ablation on")
            return
        parent = get_set(f"{self.profile.name}-synthetic", self.cache_dir)
        models = {n: self.catalog.get(n) for n in self.profile.objects}
        finetune_perception(parent, self.profile, models, scenes, self.ablation_set_name, cache_dir=self.cache_dir, progress=self.progress)

    def labelled_sets(self) -> dict[str, object]:
        """The loaded networks of Table I's columns, by column label (synthetic, +p% real, and the per-frame ablation once fine-tuned)."""
        from selfpose.evaluate.experiments import PER_FRAME_LABEL, split_label
        from selfpose.train.registry import RegistryError, get_set

        sets = {split_label(share): self.perception(name) for share, name in self._share_sets().items()}
        try:
            get_set(self.ablation_set_name, self.cache_dir)
        except RegistryError:
            return sets
        return {**sets, PER_FRAME_LABEL: self.perception(self.ablation_set_name)}

    def _table1(self) -> None:
        from selfpose.evaluate.experiments import table1

        table1(self.out, self.labelled_sets(), self.heldout_root, say=self.say)

    def _gap(self) -> None:
        from selfpose.evaluate.experiments import sim_to_real_gap

        section = sim_to_real_gap(self.out, self.perception(f"{self.profile.name}-synthetic"), self.profile, self.heldout_root)
        for row in section.tables[0].rows:
            self.say(f"    {row[0]}: synthetic {row[2]:.3f}, cell {row[3]:.3f}")

    def _poses(self) -> None:
        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.experiments import pose_figure, split_label

        by_share = {}
        for share, name in self._share_sets().items():
            label = split_label(share)
            by_share[label] = (self.scores(name, rgbd=False), self.scores(name, rgbd=True))
            self.say(f"    {label}: ADD-S AUC RGB {by_share[label][0].mean_auc():.3f}, RGB-D {by_share[label][1].mean_auc():.3f} (with SDF)")
        last_label, last = split_label(max(self._share_sets())), self._share_sets()[max(self._share_sets())]
        default = InitSettings().filter.particles
        by_particles = {default: by_share[last_label]}
        for n in self.settings.particle_counts:
            if n != default:
                by_particles[n] = (self.scores(last, rgbd=False, particles=n), self.scores(last, rgbd=True, particles=n))
                self.say(f"    {n} particles: ADD-S AUC RGB {by_particles[n][0].mean_auc():.3f}, RGB-D {by_particles[n][1].mean_auc():.3f}")
        posecnn = None
        if self.profile.rotation_head:  # PoseCNN's baseline beside the filter, on every set
            posecnn = {split_label(share): self.posecnn_scores(name) for share, name in self._share_sets().items()}
            for label, sc in posecnn.items():
                self.say(f"    {label}: PoseCNN ADD-S AUC {sc.mean_auc('add_s_filter_m'):.3f}, + SDF {sc.mean_auc():.3f}")
        pose_figure(self.out, by_share, dict(sorted(by_particles.items())), particles_label=f"{last_label} networks", posecnn=posecnn)

    def _grasping(self) -> None:
        from selfpose.evaluate.grasping import GraspingSettings, grasping_section, grasping_trials

        settings = GraspingSettings(scenes=self.settings.grasp_scenes, objects_per_scene=self.settings.grasp_objects, seed=self.settings.seed + 50_000)
        results = []
        for label, name in (("synthetic only", f"{self.profile.name}-synthetic"), ("fine-tuned", self.round_set_name(self.settings.rounds))):
            results.append(grasping_trials(self.perception(name), self.catalog, settings, label=label, cache_dir=self.cache_dir,
                                           progress=lambda t: self.say(f"    {t.object}: {t.reason}")))
        section = grasping_section(results, note=f"{settings.scenes} scene(s) of {settings.objects_per_scene} objects per network set.")
        write_section(self.out, section)

    def _example(self) -> None:
        from selfpose.evaluate.experiments import example_figure

        example_figure(self.out, self.perception(f"{self.profile.name}-synthetic"), self.perception(self.round_set_name(self.settings.rounds)), self.heldout_root)

    def _gallery(self) -> None:
        from dataclasses import replace as with_

        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.experiments import pose_gallery

        settings = with_(InitSettings(), filter=with_(InitSettings().filter, use_depth=True))
        pose_gallery(self.out, self.perception(f"{self.profile.name}-synthetic"), self.perception(self.round_set_name(self.settings.rounds)),
                     self.heldout_root, settings, cache_dir=self.cache_dir)

    def _labels(self) -> None:
        from selfpose.evaluate.labels import labels_section

        rounds = range(1, self.settings.rounds + 1)
        write_section(self.out, labels_section([self.round_root(r) for r in rounds], self.catalog, self.state.stages, self.out,
                                               per_frame=[self.ablation_root(r) for r in rounds]))

    def _report(self) -> None:
        from selfpose.evaluate.report import write_report

        write_section(self.out, self.summary_section())
        html, _ = write_report(self.out, title=f"selfpose run, {self.profile.name} profile")
        self.say(f"    wrote {html}")

    def summary_section(self) -> Section:
        stages = self.state.stages
        machine = f"{platform.machine()}, {os.cpu_count()} cores, Python {platform.python_version()}"
        return Section(
            name="summary", title="The run", order=0,
            text=[f"Profile {self.profile.name}: objects {', '.join(self.profile.objects)}. Machine: {machine}. "
                  f"Stages that ran before an interruption keep their time from then."],
            tables=[Table("Time per stage", ["stage", "seconds", "minutes"], [[k, v, v / 60] for k, v in stages.items()] +
                          [["total", sum(stages.values()), sum(stages.values()) / 60]])],
            figures={"stages": stages, "settings": self.state.settings},
        )
