"""``selfpose learn``'s evaluation: the simulated cell it collects in, held-out scenes holding the new object, before and after.

:class:`SimulatedLearn` is the :class:`~selfpose.pipeline.learn.LearnHarness`
the command hands the job: a simulated world to collect in, held-out scenes
labelled with the world's truth (each holds the new object beside known ones),
and the scores of the set before (the object known by auto-encoder only) and
after learning: per-object segmentation F1 with paired 95% intervals over the
images, the new object's ADD-S AUC (RGB-D filter and SDF refinement) with its
interval, and the report. Evaluation only: the job never sees the truth.
"""

from __future__ import annotations

import json
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import asdict, replace

import numpy as np

from selfpose.cache import atomic_write_bytes
from selfpose.evaluate.results import Image, Section, Table, write_section
from selfpose.pipeline.job import Cell
from selfpose.pipeline.learn import LearnJob
from selfpose.train.registry import get_set
from selfpose.world.config import WorldConfig

SECTION = "learn"


class SimulatedLearn:
    """The learn job's harness in simulation; ``world_config(seed)`` gives each world's configuration."""

    def __init__(self, job: LearnJob, world_config: Callable[[int], WorldConfig] | None = None):
        self.job = job
        self.world_config = world_config or (lambda seed: WorldConfig(seed=seed))

    @classmethod
    def harness(cls, world_config: Callable[[int], WorldConfig] | None = None) -> Callable[[LearnJob], SimulatedLearn]:
        return lambda job: cls(job, world_config)

    @contextmanager
    def cell(self, seed: int) -> Iterator[Cell]:
        from selfpose.world.factory import make_world

        with make_world(self.world_config(seed), self.job.catalog, self.job.cache_dir) as world:
            yield Cell(world.robot, world.camera, world.workspace)

    def heldout(self) -> None:
        from selfpose.evaluate.heldout import make_heldout

        job = self.job
        make_heldout(job.heldout_root, [*job.known, job.name], job.catalog, job.settings.heldout, cache_dir=job.cache_dir,
                     progress=lambda m: job.say(f"    {m}"), world_config=self.world_config(0), always=job.name)

    def evaluate(self) -> None:
        """Both sets' F1 per object (scored over the learned set's classes) and the new object's pose scores, into ``<out>/learn_scores.json``."""
        from selfpose.estimation.initialization import InitSettings
        from selfpose.evaluate.heldout import score_poses, score_segmentation
        from selfpose.evaluate.perception import f1_difference

        job = self.job
        before, after = job.perception(job.parent.name), job.perception(job.learned_name)
        seg = {label: score_segmentation(p, job.heldout_root, classes=after.classes) for label, p in (("before", before), ("after", after))}
        gain = f1_difference(seg["before"], seg["after"])
        base = InitSettings()
        settings = replace(base, filter=replace(base.filter, use_depth=True), refinement=True)
        poses = {}
        for label, p in (("before", before), ("after", after)):
            scores = score_poses(p, job.heldout_root, settings, cache_dir=job.cache_dir, limit=job.settings.pose_images, only=[job.name])
            poses[label] = [asdict(r) for r in scores.records if r.name == job.name]
            job.say(f"    {label}: {job.name} F1 {seg[label].f1()[job.name]:.3f}, ADD-S AUC {scores.auc(name=job.name):.3f}; "
                    f"known objects' mean F1 {_mean(seg[label].f1(), job.known):.3f}")
        doc = {"object": job.name, "before": job.parent.name, "after": job.learned_name, "images": len(seg["before"].per_image), "scenes": seg["before"].scenes,
               "f1": {label: s.f1() for label, s in seg.items()}, "f1_gain": {n: list(v) for n, v in gain.items()}, "poses": poses}
        atomic_write_bytes(job.out / "learn_scores.json", json.dumps(doc, indent=1).encode())

    def report(self) -> None:
        from selfpose.evaluate.report import write_report

        job = self.job
        images = [self._looks()] if job.name in get_set(job.learned_name, job.cache_dir).looks else []
        write_section(job.out, learn_section(json.loads((job.out / "learn_scores.json").read_text()), job.state.stages, images))
        html, _ = write_report(job.out, title=f"selfpose learn {job.name}")
        job.say(f"    wrote {html}")


    def _looks(self) -> Image:
        """The new object as the networks knew it before and after, and as the world shows it: ``<out>/looks/<name>.png``."""
        from selfpose.render.contact_sheet import looks_sheet, save_png
        from selfpose.render.renderer import Renderer

        job = self.job
        before = job.perception(job.parent.name).models[job.name]
        after = job.perception(job.learned_name).models[job.name]
        with Renderer() as renderer:
            sheet = looks_sheet([("imported", before, "catalog"), ("learned", after, "catalog"), ("the world", before, "physical")], renderer=renderer)
        rel = f"looks/{job.name}.png"
        save_png(sheet, job.out / rel)
        return Image(rel, f"{job.name}: its catalog look as imported and as learned from the robot's labels, and what the world shows")


def learn_section(doc: dict, stages: dict[str, float], images: list[Image] = ()) -> Section:
    """The report's section of one learned object from ``learn_scores.json`` (``images``: pictures to show with it)."""
    from selfpose.evaluate.pose_metrics import auc

    name, f1 = doc["object"], doc["f1"]
    known = [n for n in f1["after"] if n != name]
    pose = {label: [r["add_s_m"] for r in doc["poses"][label]] for label in ("before", "after")}
    auc_gain = paired_auc_difference(doc["poses"]["before"], doc["poses"]["after"])
    rows = [[n + (" (new)" if n == name else ""), f1["before"][n], f1["after"][n], _interval(doc["f1_gain"][n])] for n in [name, *known]]
    rows.append(["MEAN (known objects)", _mean(f1["before"], known), _mean(f1["after"], known), "–"])
    return Section(
        name=SECTION, title=f"Learning {name}: the robot teaches the networks its look", order=5,
        text=[f"Before: model set {doc['before']}, {name} known by its auto-encoder only (found from depth, accepted on its shape). "
              f"After: {doc['after']}, its segmentation class and auto-encoder fine-tuned on the scenes the robot labelled. "
              f"Scored on {doc['images']} held-out images, each with {name} beside known objects (oracle truth); "
              f"intervals are paired 95% bootstraps over the {'scenes, each with all its views (F1), and over the images (pose)' if doc.get('scenes') else 'images'}."
              + (" Its catalog look was one plain colour; learning first gave it colours per vertex from the labelled views." if images else "")],
        images=list(images),
        tables=[
            Table("Segmentation F1 per object, before and after", ["object", "before", "after", "after − before [95%]"], rows),
            Table(f"{name}: pose (RGB-D filter + SDF refinement)", ["", "before", "after", "after − before [95%]"],
                  [["ADD-S AUC", auc(pose["before"]), auc(pose["after"]), _interval(auc_gain)],
                   ["objects scored", len(pose["before"]), len(pose["after"]), "–"]]),
            Table("Time per stage", ["stage", "seconds", "minutes"], [[k, v, v / 60] for k, v in stages.items()] +
                  [["total", sum(stages.values()), sum(stages.values()) / 60]]),
        ],
        figures={"f1": f1, "f1_gain": doc["f1_gain"], "add_s_auc": {"before": auc(pose["before"]), "after": auc(pose["after"]), "gain": list(auc_gain)},
                 "stages": stages},
    )


def paired_auc_difference(before: list[dict], after: list[dict], samples: int = 2000, level: float = 0.95, seed: int = 0) -> tuple[float, float, float]:
    """ADD-S AUC after minus before on the images both scored: (difference, low, high), a paired percentile bootstrap over images."""
    from selfpose.evaluate.pose_metrics import MAX_THRESHOLD_M

    a = {r["image"]: r["add_s_m"] for r in before}
    b = {r["image"]: r["add_s_m"] for r in after}
    common = sorted(set(a) & set(b))
    if not common:
        return (float("nan"),) * 3

    def score(e):
        e = np.where(np.isfinite(e), e, np.inf)
        return 1.0 - np.minimum(e, MAX_THRESHOLD_M) / MAX_THRESHOLD_M

    sa, sb = score(np.array([a[k] for k in common])), score(np.array([b[k] for k in common]))
    idx = np.random.default_rng(seed).integers(0, len(common), (samples, len(common)))
    d = sb[idx].mean(1) - sa[idx].mean(1)
    lo, hi = np.percentile(d, [(1 - level) / 2 * 100, (1 + level) / 2 * 100])
    return float(sb.mean() - sa.mean()), float(lo), float(hi)


def _interval(d) -> str:
    point, lo, hi = d
    return "n/a" if not np.isfinite(point) else f"{point:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def _mean(f1: dict[str, float], names: list[str]) -> float:
    vals = [f1[n] for n in names if n in f1 and np.isfinite(f1[n])]
    return float(np.mean(vals)) if vals else float("nan")
