"""The main job's evaluation: the simulated cell it collects in, its truth recording, and every stage that scores.

:class:`SimulatedRun` is the :class:`~selfpose.pipeline.job.Harness` that
``selfpose run`` hands the job (:mod:`selfpose.pipeline.job`, the loop's own
stages): a simulated world per collection round, whose frame hook records the
truth of every frame the loop labelled (to score the self-made labels; the loop
never sees it), the held-out scenes with the world's truth, the per-round scores
and the paper's experiments (Table I, the sim-to-real gap, the pose figure,
Table II, the figures, the labels against the truth) and the report.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, dataclass, replace
from functools import partial
from pathlib import Path

from selfpose.cache import atomic_write_bytes
from selfpose.cli.cell import SimulatedCell
from selfpose.evaluate.results import Plot, Section, Series, Table, write_section
from selfpose.machine import describe
from selfpose.pipeline.job import Cell, MainJob, ParallelCells, Step
from selfpose.train.side_by_side import TrainJob
from selfpose.world.config import WorldConfig

EXPERIMENTS = ("table1", "gap", "poses", "grasping", "example", "gallery", "labels")


TRUTH_PIECES = "truth_scenes"  # parallel collection: per scene index, the truth of its frames, until the logs are put together in dataset order


def _truth_line(world, frame) -> str:
    truth = world.oracle.truth(frame)
    return json.dumps({n: truth.T_cam_obj[i].tolist() for i, n in truth.names.items()}) + "\n"


def heldout_work(root: Path, objects: list[str], settings, world_config: WorldConfig, cache_dir, *, renderer, progress: bool, on_step) -> Path:
    """:func:`~selfpose.evaluate.heldout.make_heldout` as a :class:`~selfpose.train.side_by_side.TrainJob`'s work: its
    steps are the scenes made (told to ``on_step`` where it runs in a worker)."""
    from selfpose.evaluate.heldout import make_heldout
    from selfpose.objects.catalog import Catalog

    made = [0]

    def scene_done(_: str) -> None:
        made[0] += 1
        if on_step is not None:
            on_step(made[0])

    return make_heldout(root, objects, Catalog(cache_dir), settings, cache_dir=cache_dir, renderer=renderer, progress=scene_done, world_config=world_config)


@dataclass(frozen=True)
class TruthRecordingCell(SimulatedCell):
    """A parallel worker's simulated cell whose frame hook writes the truth of each labelled frame into the scene's staging folder (evaluation only)."""

    def frame_hook(self, world, staging):
        def on_frame(frame, tracked, saved) -> None:  # the loop never sees this
            if not (saved or tracked.all_accepted):
                return
            line = _truth_line(world, frame)
            for name, kept in (("truth.jsonl", saved), ("ablation_truth.jsonl", tracked.all_accepted)):
                if kept:
                    with (staging() / name).open("a") as f:
                        f.write(line)

        return on_frame


def _trim_truth_log(log: Path, root: Path) -> None:
    """Keep the truth of the images of finished scenes only (a resumed collection drops the scene it was in)."""
    from selfpose.data.bop import dataset_stats

    if not log.is_file():
        return
    keep = dataset_stats(root).images if (root / "objects.json").is_file() else 0
    lines = log.read_text().splitlines()[:keep]
    atomic_write_bytes(log, "".join(line + "\n" for line in lines).encode())


class SimulatedRun:
    """The main job's harness in simulation (see the module docstring); ``world_config(seed)`` gives each world's configuration."""

    def __init__(self, job: MainJob, world_config: Callable[[int], WorldConfig] | None = None):
        self.job = job
        self.world_config = world_config or (lambda seed: WorldConfig(seed=seed))
        self._filter_runs: dict[str, object] = {}

    @classmethod
    def harness(cls, world_config: Callable[[int], WorldConfig] | None = None) -> Callable[[MainJob], SimulatedRun]:
        """What :class:`MainJob` takes: ``MainJob(out, SimulatedRun.harness(), ...)``."""
        return lambda job: cls(job, world_config)

    @contextmanager
    def cell(self, seed: int, round_index: int) -> Iterator[Cell]:
        """A simulated world for collection round ``round_index``; its frame hook appends the truth of each labelled frame to the round's truth logs."""
        from selfpose.world.factory import make_world

        job, r = self.job, round_index
        truth_log, ablation_log = job.round_root(r) / "truth.jsonl", job.ablation_root(r) / "truth.jsonl"
        _trim_truth_log(truth_log, job.round_root(r))
        _trim_truth_log(ablation_log, job.ablation_root(r))
        with make_world(self.world_config(seed), job.catalog, job.cache_dir) as world:
            def on_frame(frame, tracked, saved) -> None:  # evaluation only: the loop never sees this
                if not (saved or tracked.all_accepted):
                    return
                line = _truth_line(world, frame)
                for log, kept in ((truth_log, saved), (ablation_log, tracked.all_accepted)):  # fused labels; the per-frame ablation's
                    if kept:
                        with log.open("a") as f:
                            f.write(line)

            yield Cell(world.robot, world.camera, world.workspace, on_frame)

    def parallel_cells(self, seed: int, round_index: int, settings, model_set: str) -> ParallelCells:
        """Round ``round_index`` over many cells: each worker records the truth of its scenes' frames; the round's truth logs are put together in dataset order."""
        from selfpose.collect.loop import read_run_log
        job, r = self.job, round_index
        roots = {"truth.jsonl": job.round_root(r), "ablation_truth.jsonl": job.ablation_root(r)}
        cell = TruthRecordingCell(model_set, settings, self.world_config(seed), str(job.cache_dir) if job.cache_dir else None)

        def on_merged(staging: Path, record) -> None:
            for name, root in roots.items():
                piece = staging / name
                atomic_write_bytes(root / TRUTH_PIECES / f"{record.index:06d}.jsonl", piece.read_bytes() if piece.is_file() else b"")

        def finish() -> None:
            pieces = {name: root / TRUTH_PIECES for name, root in roots.items()}
            records = sorted(read_run_log(job.round_root(r)), key=lambda rec: rec.index)
            by_scene = sorted((rec.scene_id, rec.index) for rec in records if rec.scene_id is not None)
            ablation = job.ablation_root(r) / "train"
            ablation_indices = sorted(int(p.name) for p in ablation.iterdir() if p.is_dir() and p.name.isdigit()) if ablation.is_dir() else []
            for name, order in (("truth.jsonl", [i for _, i in by_scene]), ("ablation_truth.jsonl", ablation_indices)):
                lines = b"".join((pieces[name] / f"{i:06d}.jsonl").read_bytes() for i in order if (pieces[name] / f"{i:06d}.jsonl").is_file())
                atomic_write_bytes(roots[name] / "truth.jsonl", lines)

        return ParallelCells(cell, on_merged, finish)

    def experiments(self) -> list[Step]:
        """The experiments' stages in order, then the report."""
        s = self.job.settings
        return [
            ("table1", "Table I: segmentation F1 per object", self.table1),
            ("gap", "the sim-to-real gap: synthetic test scenes against the cell", self.gap),
            ("poses", "the pose figure: ADD / ADD-S AUC against real data and particles", self.poses),
            ("grasping", f"Table II: grasping, {s.grasp_scenes} scene(s) of {s.grasp_objects} objects, before and after", self.grasping),
            ("example", "the example figure", self.example),
            ("gallery", "held-out frames with estimated poses, before and after", self.gallery),
            ("labels", "the self-made labels against the truth", self.labels),
            ("report", "the report", self.report),
        ]

    def heldout(self) -> None:
        from selfpose.evaluate.heldout import make_heldout

        make_heldout(self.job.heldout_root, list(self.job.profile.objects), self.job.catalog, self.job.settings.heldout, cache_dir=self.job.cache_dir,
                     progress=lambda m: self.job.say(f"    {m}"), world_config=self.world_config(0))

    def heldout_job(self) -> TrainJob | None:
        """The held-out scenes as a job for the synthetic networks' pool: the same scenes (same seeds and world), made in
        a worker after the trainings; None once they are made."""
        from selfpose.evaluate.heldout import DONE_MARK

        if (self.job.heldout_root / DONE_MARK).is_file():
            return None
        s = self.job.settings.heldout
        return TrainJob(f"held-out scenes ({s.scenes})", s.scenes, partial(heldout_work, self.job.heldout_root, list(self.job.profile.objects),
                                                                           s, self.world_config(0), self.job.cache_dir))

    def evaluate_round(self, r: int) -> None:
        from selfpose.evaluate.heldout import score_segmentation

        rows_path = self.job.out / "rounds.json"
        rounds = json.loads(rows_path.read_text()) if rows_path.is_file() else {}
        for label, name in ([("0", f"{self.job.profile.name}-synthetic")] if "0" not in rounds else []) + [(str(r), self.job.round_set_name(r))]:
            p = self.job.perception(name)
            seg = score_segmentation(p, self.job.heldout_root)
            rgbd = self.scores(name, rgbd=True)
            rounds[label] = {"models": name, "f1": seg.mean_f1(), "add_s_auc": rgbd.mean_auc("add_s_m"), "add_auc": rgbd.mean_auc("add_m"),
                             "images": len(self.job.train_scenes(1.0, rounds=int(label))) if label != "0" else 0}
            self.job.say(f"    {name}: F1 {rounds[label]['f1']:.3f}, ADD-S AUC {rounds[label]['add_s_auc']:.3f} (RGB-D + SDF)")
        atomic_write_bytes(rows_path, json.dumps(rounds, indent=1).encode())
        keys = sorted(rounds, key=int)
        write_section(self.job.out, Section(
            name="rounds", title="Rounds: collection and fine-tuning, scored on the held-out scenes", order=15,
            text=["Round 0 is the synthetic-only networks; round r fine-tunes them on every scene collected in rounds 1…r, "
                  "each round collecting with the newest networks. Pose: RGB-D filter with SDF refinement."],
            tables=[Table("Held-out scores per round", ["round", "networks", "training scenes", "F1 mean", "ADD AUC", "ADD-S AUC"],
                          [[int(k), rounds[k]["models"], rounds[k]["images"], rounds[k]["f1"], rounds[k]["add_auc"], rounds[k]["add_s_auc"]] for k in keys])],
            plots=[Plot("Held-out scores per round", "round", "score", [Series(m, [float(k) for k in keys], [rounds[k][key] for k in keys])
                                                                        for m, key in (("F1", "f1"), ("ADD-S AUC", "add_s_auc"))], y_range=(0.0, 1.0))],
            figures=rounds,
        ))

    def filter_runs(self, name: str):
        """The filter runs a set did on the held-out images in this process (:class:`~selfpose.estimation.initialization.FilterRuns`), shared by its scorings."""
        from selfpose.estimation.initialization import FilterRuns

        if name not in self._filter_runs:
            self._filter_runs[name] = FilterRuns(self.job.perception(name))
        return self._filter_runs[name]

    def scores(self, name: str, rgbd: bool, particles: int | None = None):
        """Pose scores of a set on the held-out images (one filter), kept under ``<out>/scores/`` for the stages after."""
        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.heldout import PoseRecord, PoseScores, score_poses

        base = InitSettings()
        n = particles or base.filter.particles
        path = self.job.out / "scores" / f"{name}-{'rgbd' if rgbd else 'rgb'}-{n}.json"
        if path.is_file():
            return PoseScores([PoseRecord(**r) for r in json.loads(path.read_text())])
        settings = replace(base, filter=replace(base.filter, use_depth=rgbd, particles=n), refinement=True)
        scores = score_poses(self.job.perception(name), self.job.heldout_root, settings, cache_dir=self.job.cache_dir, limit=self.job.settings.pose_images,
                             runs=self.filter_runs(name))
        atomic_write_bytes(path, json.dumps([asdict(r) for r in scores.records]).encode())
        return scores

    def posecnn_scores(self, name: str):
        """PoseCNN's scores of a set on the held-out images (its rotation head made first if it has none), kept as :meth:`scores` keeps them."""
        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.experiments import posecnn_scores
        from selfpose.evaluate.heldout import PoseRecord, PoseScores
        from selfpose.train.registry import get_set
        from selfpose.train.rotation_head import load_set_rotation_head, set_rotation_head

        path = self.job.out / "scores" / f"{name}-posecnn.json"
        if path.is_file():
            return PoseScores([PoseRecord(**r) for r in json.loads(path.read_text())])
        perception = self.job.perception(name)
        model_set = set_rotation_head(get_set(name, self.job.cache_dir), self.job.profile, perception.models, cache_dir=self.job.cache_dir, progress=self.job.progress)
        scores = posecnn_scores(perception, load_set_rotation_head(model_set, perception), self.job.heldout_root, InitSettings(),
                                cache_dir=self.job.cache_dir, limit=self.job.settings.pose_images)
        atomic_write_bytes(path, json.dumps([asdict(r) for r in scores.records]).encode())
        return scores

    def labelled_sets(self) -> dict[str, object]:
        """The loaded networks of Table I's columns, by column label (synthetic, +p% real, and the per-frame ablation once fine-tuned)."""
        from selfpose.evaluate.experiments import PER_FRAME_LABEL, split_label
        from selfpose.train.registry import RegistryError, get_set

        sets = {split_label(share): self.job.perception(name) for share, name in self.job.share_sets().items()}
        try:
            get_set(self.job.ablation_set_name, self.job.cache_dir)
        except RegistryError:
            return sets
        return {**sets, PER_FRAME_LABEL: self.job.perception(self.job.ablation_set_name)}

    def table1(self) -> None:
        from selfpose.evaluate.experiments import table1

        table1(self.job.out, self.labelled_sets(), self.job.heldout_root, say=self.job.say)

    def gap(self) -> None:
        from selfpose.evaluate.experiments import sim_to_real_gap

        section = sim_to_real_gap(self.job.out, self.job.perception(f"{self.job.profile.name}-synthetic"), self.job.profile, self.job.heldout_root)
        for row in section.tables[0].rows:
            self.job.say(f"    {row[0]}: synthetic {row[2]:.3f}, cell {row[3]:.3f}")

    def poses(self) -> None:
        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.experiments import pose_figure, split_label

        by_share = {}
        for share, name in self.job.share_sets().items():
            label = split_label(share)
            by_share[label] = (self.scores(name, rgbd=False), self.scores(name, rgbd=True))
            self.job.say(f"    {label}: ADD-S AUC RGB {by_share[label][0].mean_auc():.3f}, RGB-D {by_share[label][1].mean_auc():.3f} (with SDF)")
        last_label, last = split_label(max(self.job.share_sets())), self.job.share_sets()[max(self.job.share_sets())]
        default = InitSettings().filter.particles
        by_particles = {default: by_share[last_label]}
        for n in self.job.settings.particle_counts:
            if n != default:
                by_particles[n] = (self.scores(last, rgbd=False, particles=n), self.scores(last, rgbd=True, particles=n))
                self.job.say(f"    {n} particles: ADD-S AUC RGB {by_particles[n][0].mean_auc():.3f}, RGB-D {by_particles[n][1].mean_auc():.3f}")
        posecnn = None
        if self.job.profile.rotation_head:  # PoseCNN's baseline beside the filter, on every set
            posecnn = {split_label(share): self.posecnn_scores(name) for share, name in self.job.share_sets().items()}
            for label, sc in posecnn.items():
                self.job.say(f"    {label}: PoseCNN ADD-S AUC {sc.mean_auc('add_s_filter_m'):.3f}, + SDF {sc.mean_auc():.3f}")
        pose_figure(self.job.out, by_share, dict(sorted(by_particles.items())), particles_label=f"{last_label} networks", posecnn=posecnn)

    def grasping(self) -> None:
        from selfpose.evaluate.grasping import GraspingSettings, grasping_section, grasping_trials

        settings = GraspingSettings(scenes=self.job.settings.grasp_scenes, objects_per_scene=self.job.settings.grasp_objects, seed=self.job.settings.seed + 50_000)
        results = []
        for label, name in (("synthetic only", f"{self.job.profile.name}-synthetic"), ("fine-tuned", self.job.round_set_name(self.job.settings.rounds))):
            results.append(grasping_trials(self.job.perception(name), self.job.catalog, settings, label=label, cache_dir=self.job.cache_dir,
                                           progress=lambda t: self.job.say(f"    {t.object}: {t.reason}")))
        section = grasping_section(results, note=f"{settings.scenes} scene(s) of {settings.objects_per_scene} objects per network set.")
        write_section(self.job.out, section)

    def example(self) -> None:
        from selfpose.evaluate.experiments import example_figure

        example_figure(self.job.out, self.job.perception(f"{self.job.profile.name}-synthetic"), self.job.perception(self.job.round_set_name(self.job.settings.rounds)), self.job.heldout_root)

    def gallery(self) -> None:
        from dataclasses import replace as with_

        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.experiments import pose_gallery
        from selfpose.evaluate.heldout import heldout_images, spread

        settings = with_(InitSettings(), filter=with_(InitSettings().filter, use_depth=True))
        names = (f"{self.job.profile.name}-synthetic", self.job.round_set_name(self.job.settings.rounds))
        # from the images the pose figure scored: their filter runs are done (in this process) and the gallery shows them
        scored = spread(heldout_images(self.job.heldout_root), self.job.settings.pose_images)
        pose_gallery(self.job.out, *(self.job.perception(n) for n in names), self.job.heldout_root, settings, cache_dir=self.job.cache_dir,
                     images=scored, runs=tuple(self.filter_runs(n) for n in names))

    def labels(self) -> None:
        from selfpose.evaluate.labels import labels_section

        rounds = range(1, self.job.settings.rounds + 1)
        write_section(self.job.out, labels_section([self.job.round_root(r) for r in rounds], self.job.catalog, self.job.state.stages, self.job.out,
                                               per_frame=[self.job.ablation_root(r) for r in rounds]))

    def report(self) -> None:
        from selfpose.evaluate.report import write_report

        write_section(self.job.out, self.summary_section())
        html, _ = write_report(self.job.out, title=f"selfpose run, {self.job.profile.name} profile")
        self.job.say(f"    wrote {html}")

    def summary_section(self) -> Section:
        stages = self.job.state.stages
        machine = describe()  # the networks trained here and the times depend on the CPU and the ISA torch runs
        return Section(
            name="summary", title="The run", order=0,
            text=[f"Profile {self.job.profile.name}: objects {', '.join(self.job.profile.objects)}. Machine: {machine}. "
                  f"Stages that ran before an interruption keep their time from then."],
            tables=[Table("Time per stage", ["stage", "seconds", "minutes"], [[k, v, v / 60] for k, v in stages.items()] +
                          [["total", sum(stages.values()), sum(stages.values()) / 60]])],
            figures={"stages": stages, "settings": self.job.state.settings},
        )
