"""The paper's experiments (IV) on the held-out scenes, each written as a result section for the report.

- :func:`table1`: per-object segmentation F1 of each model set (synthetic only,
  then fine-tuned with a share of the real data): the paper's Table I.
- :func:`pose_figure`: ADD and ADD-S AUC against the share of real data and
  against the particle count, for the RGB and the RGB-D filter, each before and
  after SDF refinement; accuracy–threshold curves: the paper's Fig. 5.
- :func:`example_figure`: the held-out image where fine-tuning changed the
  segmentation most, synthetic and fine-tuned overlays side by side.

Fine-tuning on shares of the data (:func:`split_sets`) always starts from the
synthetic-only networks, as the paper's Table I does; shares are nested.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np

from selfpose.evaluate.heldout import PoseScores, score_poses, score_segmentation
from selfpose.evaluate.perception import f1_difference
from selfpose.evaluate.pose_metrics import MAX_THRESHOLD_M, accuracy_curve
from selfpose.evaluate.results import Image, Plot, Section, Series, Table, write_section

Say = Callable[[str], None]

#: the paper's Table I (F1 in %): synthetic only, and +100 % real, per object
PAPER_F1 = {
    "master_chef_can": (69.3, 93.9), "cracker_box": (84.7, 93.4), "sugar_box": (83.0, 92.6), "tomato_soup_can": (83.6, 91.4),
    "mustard_bottle": (83.9, 94.2), "tuna_fish_can": (42.3, 91.6), "pudding_box": (61.6, 87.0), "gelatin_box": (66.6, 84.6),
    "potted_meat_can": (62.9, 88.6), "banana": (79.8, 89.3), "pitcher_base": (51.5, 89.6), "bleach_cleanser": (57.9, 93.4),
    "bowl": (69.8, 95.4), "mug": (69.2, 91.0), "power_drill": (66.1, 88.5), "wood_block": (64.2, 86.1), "scissors": (36.3, 78.9),
    "large_marker": (55.5, 77.1), "extra_large_clamp": (15.5, 79.1), "foam_brick": (12.2, 88.9),
}


def _quiet(_: str) -> None:
    pass


@dataclass(frozen=True)
class PoseVariant:
    """One column of the pose figure: the filter's input and whether its pose is taken after SDF refinement."""

    label: str
    rgbd: bool
    refined: bool


VARIANTS = (PoseVariant("RGB", False, False), PoseVariant("RGB + SDF", False, True), PoseVariant("RGB-D", True, False), PoseVariant("RGB-D + SDF", True, True))


def split_label(share: float) -> str:
    return "synthetic" if share == 0 else f"+{round(100 * share)}% real"


def split_sets(parent, profile, models, train_scenes: Callable[[float], list[Path]], shares: Sequence[float], *, cache_dir=None,
               progress: bool = True, renderer=None) -> dict[float, object]:
    """Model sets fine-tuned from ``parent`` (the synthetic set) on each share of the real data (0: the parent itself)."""
    from selfpose.train.finetune import finetune_perception

    out = {0.0: parent}
    for share in shares:
        if share <= 0:
            continue
        name = f"{profile.name}-real{round(100 * share)}"
        out[float(share)] = finetune_perception(parent, profile, models, train_scenes(share), name, cache_dir=cache_dir, progress=progress, renderer=renderer)
    return out


# -- Table I ---------------------------------------------------------------------------------------

PER_FRAME_LABEL = "+100% real, per-frame labels"  # Table I's ablation column: the same frames, each labelled alone (no scene fusion)


def table1(run_dir: Path, perceptions: Mapping[str, object], heldout: Path, say: Say = _quiet) -> Section:
    """Per-object F1 of each labelled set of networks on the held-out images; writes and returns the section."""
    f1, scores = {}, {}
    for label, perception in perceptions.items():
        score = scores[label] = score_segmentation(perception, heldout)
        f1[label] = {**score.f1(), "mean": score.mean_f1()}
        say(f"    F1 {label}: {f1[label]['mean']:.3f}")
    columns = list(f1)
    objects = [n for n in next(iter(f1.values())) if n != "mean"]
    paper = [PAPER_F1.get(n, (None, None)) for n in objects]
    rows = [[n, *[f1[c][n] for c in columns], *[None if p[k] is None else p[k] / 100 for k in (0, 1)]] for n, p in zip(objects, paper)]
    known = [p for p in paper if p[0] is not None]
    rows.append(["MEAN", *[f1[c]["mean"] for c in columns], *[float(np.mean([p[k] for p in known])) / 100 if known else None for k in (0, 1)]])
    along = [c for c in columns if c != PER_FRAME_LABEL]  # the ablation is no share of the data
    shares = [_share_of(c) for c in along]
    plot = Plot("Segmentation F1 against the share of real data", "% of the real training data", "F1",
                [Series(n, [100 * s for s in shares], [f1[c][n] for c in along]) for n in [*objects, "mean"]], y_range=(0.0, 1.0))
    tables = [Table("F1 per object (the paper's on its real test set beside ours)", ["object", *columns, "paper synthetic", "paper +100% real"], rows)]
    gains = {}
    if "synthetic" in scores and len(columns) > 1:
        for c in columns:
            if c != "synthetic":
                gains[c] = f1_difference(scores["synthetic"], scores[c])
        names = [*objects, "mean"]
        tables.append(Table(f"F1 gain over synthetic only, with its 95% interval (paired bootstrap over {_resampled(scores['synthetic'])})",
                            ["object", *[f"{c} − synthetic" for c in gains]],
                            [[n.upper() if n == "mean" else n, *[_interval(gains[c][n]) for c in gains]] for n in names]))
    section = Section(
        name="table1", title="Table I: segmentation F1 on the held-out scenes", order=20,
        text=["Per-pixel F1 per object on the held-out images (oracle truth), for the synthetic-only networks and for fine-tuning "
              "from them with a share of the self-labelled training scenes (labels from scene fusion). The paper: 60.8 → 88.7 mean over 20 objects.",
              *([f"The column '{PER_FRAME_LABEL}' is the ablation: the same collected frames, labelled as the loop before scene fusion labelled "
                 "them (a frame where every object's own pose passed the single-frame gate)."] if PER_FRAME_LABEL in f1 else []),
              f"{_images_of(next(iter(scores.values())))}; a gain whose interval holds 0 cannot be told from the noise of these images."],
        tables=tables, plots=[plot], figures={"f1": f1, "gain": {c: {n: list(v) for n, v in g.items()} for c, g in gains.items()}},
    )
    write_section(run_dir, section)
    return section


def _images_of(score) -> str:
    """"48 held-out images (12 scenes)", or "48 held-out images" where the images' scenes are unknown."""
    n, scenes = len(score.per_image), score.scenes
    return f"{n} held-out images ({scenes} scenes)" if scenes else f"{n} held-out images"


def _resampled(score) -> str:
    """What the F1 gain's bootstrap resamples (:func:`~selfpose.evaluate.perception.f1_difference`)."""
    return f"the {score.scenes} scenes, each with all its views" if score.scenes else f"the {len(score.per_image)} images"


def _interval(d: tuple[float, float, float]) -> str:
    point, lo, hi = d
    return "n/a" if not np.isfinite(point) else f"{point:+.3f} [{lo:+.3f}, {hi:+.3f}]"


def _share_of(label: str) -> float:
    return 0.0 if label == "synthetic" else float(label.split("%")[0].lstrip("+")) / 100


def sim_to_real_gap(run_dir: Path, perception, profile, heldout: Path, n_scenes: int = 40, renderer=None) -> Section:
    """Per object, the synthetic-only networks' F1 on unseen synthetic scenes against the held-out world scenes, beside the paper's."""
    from selfpose.data.synthetic import SyntheticScenes
    from selfpose.evaluate.perception import SegmentationScore
    from selfpose.objects.ycb import ycb_spec
    from selfpose.perception.detector import ObjectDetector

    cfg = replace(profile.segmentation.synthetic, width=640, height=480)
    scenes = SyntheticScenes([perception.models[n] for n in perception.classes], cfg, seed=profile.seed + 10_000, renderer=renderer)
    detector = ObjectDetector(perception.segmentation, perception.classes, perception.image_size)
    synthetic = SegmentationScore(list(perception.classes))
    for i in range(n_scenes):
        sample = scenes.sample(i)
        synthetic.add(detector(sample.rgb, sample.depth).labels, sample.labels)
    world = score_segmentation(perception, heldout)
    syn_f1, world_f1 = synthetic.f1(), world.f1()

    def difference(name: str) -> str:
        try:
            return ycb_spec(name).world_difference
        except KeyError:
            return "?"

    rows = [[n, difference(n), syn_f1[n], world_f1[n], world_f1[n] - syn_f1[n], PAPER_F1.get(n, (None,))[0] / 100 if n in PAPER_F1 else None]
            for n in perception.classes]
    section = Section(
        name="gap", title="The simulated sim-to-real gap, before fine-tuning", order=25,
        text=[f"Synthetic-only networks: F1 on {n_scenes} unseen synthetic scenes (640×480) against the held-out scenes of the simulated cell, "
              "per object, with how the cell's object differs from its model. The paper's column is its synthetic-only F1 on real images."],
        tables=[Table("F1, synthetic test scenes against the cell", ["object", "world differs by", "synthetic scenes", "cell", "gap", "paper (real)"], rows)],
        figures={"synthetic": syn_f1, "world": world_f1},
    )
    write_section(run_dir, section)
    return section


# -- the pose figure ---------------------------------------------------------------------------------

def variant_scores(scores_rgb: PoseScores, scores_rgbd: PoseScores) -> dict[str, tuple[PoseScores, str, str]]:
    """Variant label → (scores, ADD attribute, ADD-S attribute)."""
    out = {}
    for v in VARIANTS:
        s = scores_rgbd if v.rgbd else scores_rgb
        out[v.label] = (s, "add_m" if v.refined else "add_filter_m", "add_s_m" if v.refined else "add_s_filter_m")
    return out


def pose_scores(perception, heldout: Path, base_settings, *, particles: int | None = None, renderer=None, cache_dir=None,
                limit: int | None = None, rgb: bool = True) -> tuple[PoseScores | None, PoseScores]:
    """(RGB filter, RGB-D filter) scores on the held-out images, both with refinement (each also holds the filter's pose).

    ``rgb=False`` skips the RGB filter (None in its place).
    """
    out = []
    for rgbd in (False, True):
        if not rgbd and not rgb:
            out.append(None)
            continue
        filt = replace(base_settings.filter, use_depth=rgbd, **({"particles": particles} if particles else {}))
        out.append(score_poses(perception, heldout, replace(base_settings, filter=filt, refinement=True), renderer=renderer, cache_dir=cache_dir, limit=limit))
    return out[0], out[1]


#: PoseCNN's rows of the pose figure (the baseline, where the sets have rotation heads): regressed, and SDF-refined
POSECNN_VARIANTS = (("PoseCNN", "add_filter_m", "add_s_filter_m"), ("PoseCNN + SDF", "add_m", "add_s_m"))


def posecnn_scores(perception, head, heldout: Path, base_settings, *, renderer=None, cache_dir=None, limit: int | None = None) -> PoseScores:
    """PoseCNN's scores on the held-out images with ``head``: each record's filter fields are the regressed pose, the others the refined one."""
    from selfpose.estimation.posecnn import PoseCNNEstimator, PoseCNNSettings

    estimator = PoseCNNEstimator(perception, head, PoseCNNSettings(refinement=True, refine=base_settings.refine, gate=base_settings.gate),
                                 renderer=renderer, cache_dir=cache_dir)
    return score_poses(perception, heldout, base_settings, renderer=renderer, cache_dir=cache_dir, limit=limit, estimator=estimator)


def pose_figure(run_dir: Path, by_share: Mapping[str, tuple[PoseScores, PoseScores]], by_particles: Mapping[int, tuple[PoseScores, PoseScores]],
                particles_label: str, posecnn: Mapping[str, PoseScores] | None = None) -> Section:
    """The pose figure from scores per model set (``by_share``: label → (RGB, RGB-D)) and per particle count of one set.

    ``posecnn`` (label → :func:`posecnn_scores`, every label of ``by_share``)
    adds PoseCNN's rows beside the filter's on the "% real data" axis.
    """
    figures: dict = {"by_share": {}, "by_particles": {}, "time_s": {}}
    rows = [v.label for v in VARIANTS] + ([label for label, _, _ in POSECNN_VARIANTS] if posecnn else [])
    for label, (rgb, rgbd) in by_share.items():
        scored = dict(variant_scores(rgb, rgbd))
        if posecnn:
            scored |= {v: (posecnn[label], a, b) for v, a, b in POSECNN_VARIANTS}
        figures["by_share"][label] = {v: {"add_auc": s.mean_auc(a), "add_s_auc": s.mean_auc(b),
                                          "per_object": {n: {"add_auc": s.auc(a, n), "add_s_auc": s.auc(b, n)} for n in s.objects()}}
                                      for v, (s, a, b) in scored.items()}
        figures["time_s"][label] = {"RGB": rgb.mean_time(), "RGB-D": rgbd.mean_time(), **({"PoseCNN": posecnn[label].mean_time()} if posecnn else {})}
    for n, (rgb, rgbd) in by_particles.items():
        figures["by_particles"][str(n)] = {v: {"add_auc": s.mean_auc(a), "add_s_auc": s.mean_auc(b)} for v, (s, a, b) in variant_scores(rgb, rgbd).items()}
    labels = list(by_share)
    shares = [100 * _share_of(c) for c in labels]
    tables = [
        Table(f"{metric} AUC (mean over objects) against the share of real data", ["filter", *labels],
              [[v, *[figures["by_share"][c][v][key] for c in labels]] for v in rows])
        for metric, key in (("ADD-S", "add_s_auc"), ("ADD", "add_auc"))
    ]
    first, last = labels[0], labels[-1]
    objects = sorted(figures["by_share"][last]["RGB-D + SDF"]["per_object"])
    tables.append(Table(f"Per object, ADD / ADD-S AUC: {first} → {last}", ["object", *[f"{v.label} {first}" for v in VARIANTS[1::2]], *[f"{v.label} {last}" for v in VARIANTS[1::2]]],
                        [[n, *[_pair(figures["by_share"][c][v.label]["per_object"].get(n)) for c in (first, last) for v in VARIANTS[1::2]]] for n in objects]))
    methods = ["RGB", "RGB-D", *(["PoseCNN"] if posecnn else [])]
    tables.append(Table("Time per object (s), initialization with refinement", ["networks", *methods],
                        [[c, *[figures["time_s"][c][m] for m in methods]] for c in labels]))
    plots = [Plot(f"{metric} AUC against the share of real data", "% of the real training data", f"{metric} AUC",
                  [Series(v, shares, [figures["by_share"][c][v][key] for c in labels]) for v in rows], y_range=(0.0, 1.0))
             for metric, key in (("ADD-S", "add_s_auc"), ("ADD", "add_auc"))]
    if by_particles:
        counts = sorted(by_particles)
        tables.append(Table(f"ADD-S AUC against the particle count ({particles_label})", ["filter", *[str(n) for n in counts]],
                            [[v.label, *[figures["by_particles"][str(n)][v.label]["add_s_auc"] for n in counts]] for v in VARIANTS]))
        plots.append(Plot(f"ADD-S AUC against the particle count ({particles_label})", "particles", "ADD-S AUC",
                          [Series(v.label, [float(n) for n in counts], [figures["by_particles"][str(n)][v.label]["add_s_auc"] for n in counts]) for v in VARIANTS],
                          y_range=(0.0, 1.0)))
    curves = []
    for c in (first, last):
        s, _, b = variant_scores(*by_share[c])["RGB-D + SDF"]
        x, y = accuracy_curve([getattr(r, b) for r in s.records], steps=50)
        curves.append(Series(f"{c}, RGB-D + SDF", [100 * t for t in x.tolist()], y.tolist()))
    plots.append(Plot("Accuracy against the ADD-S threshold", "threshold (cm)", "share of objects", curves, y_range=(0.0, 1.0)))
    section = Section(
        name="poses", title="The pose figure: ADD and ADD-S AUC on the held-out scenes", order=30,
        text=[f"Areas under the accuracy–threshold curve up to {100 * MAX_THRESHOLD_M:.0f} cm (mean over objects). 'SDF' is the pose after "
              "SDF refinement; without it, the same run's filter estimate before refinement. Not found counts as a miss."],
        tables=tables, plots=plots, figures=figures,
    )
    write_section(run_dir, section)
    return section


def _pair(d) -> str:
    return "–" if not d else f"{d['add_auc']:.3f} / {d['add_s_auc']:.3f}"


# -- the example figure ----------------------------------------------------------------------------

def example_figure(run_dir: Path, before, after, heldout: Path, labels: tuple[str, str] = ("synthetic only", "fine-tuned")) -> Section:
    """The held-out image whose segmentation F1 gained most from fine-tuning: both overlays, side by side."""
    from PIL import Image as PILImage

    from selfpose.data.bop import object_names, read_image, read_scene_gt
    from selfpose.evaluate.heldout import heldout_images, truth_labels
    from selfpose.evaluate.perception import SegmentationScore
    from selfpose.perception.detector import ObjectDetector
    from selfpose.perception.overlay import segmentation_overlay

    names = object_names(heldout)
    detectors = [ObjectDetector(p.segmentation, p.classes, p.image_size) for p in (before, after)]
    best = None
    for scene, image_id in heldout_images(heldout):
        rgb, depth, _ = read_image(scene, image_id)
        truth = truth_labels(scene, image_id, read_scene_gt(scene)[image_id], names, before.classes, depth.shape)
        segs, f1 = [], []
        for det in detectors:
            seg = det(rgb, depth)
            score = SegmentationScore(list(before.classes))
            score.add(seg.labels, truth)
            segs.append(seg)
            f1.append(score.mean_f1())
        gain = f1[1] - f1[0]
        if best is None or gain > best[0]:
            best = (gain, scene, image_id, rgb, segs, f1)
    gain, scene, image_id, rgb, segs, f1 = best
    images = []
    for label, seg, f in zip(labels, segs, f1):
        rel = f"examples/{label.replace(' ', '_')}.png"
        (Path(run_dir) / rel).parent.mkdir(parents=True, exist_ok=True)
        PILImage.fromarray(segmentation_overlay(rgb, seg, before.classes)[:, rgb.shape[1]:]).save(Path(run_dir) / rel)
        images.append(Image(rel, f"{label}: mean F1 {f:.3f}"))
    section = Section(
        name="example", title="Example: a frame the synthetic networks get wrong", order=40,
        text=[f"Held-out image {scene.name}/{image_id}, where fine-tuning gained most (mean F1 {f1[0]:.3f} → {f1[1]:.3f}). Class map over the image."],
        images=images, figures={"image": f"{scene.name}/{image_id}", "f1": f1},
    )
    write_section(run_dir, section)
    return section


def pose_gallery(run_dir: Path, before, after, heldout: Path, settings, count: int = 4, labels: tuple[str, str] = ("synthetic only", "fine-tuned"),
                 renderer=None, cache_dir=None, images: list | None = None, runs: tuple | None = None) -> Section:
    """``count`` held-out images with the estimated poses' outlines (green: accepted by the gate, red: not), before and after fine-tuning.

    ``images``: the (scene, image id) pairs to pick from (default every held-out image); ``runs``: the two
    sets' :class:`~selfpose.estimation.initialization.FilterRuns` (filter runs already done on these images).
    """
    from PIL import Image as PILImage

    from selfpose.data.bop import object_names, read_image, read_scene_gt
    from selfpose.estimation.initialization import PoseInitializer
    from selfpose.estimation.overlay import pose_overlay
    from selfpose.evaluate.heldout import heldout_images

    names = object_names(heldout)
    images = heldout_images(heldout) if images is None else list(images)
    picks = [images[int(i)] for i in np.linspace(0, len(images) - 1, min(count, len(images))).round()]
    gallery = []
    for k, (scene, image_id) in enumerate(picks):
        rgb, depth, K = read_image(scene, image_id)
        objects = [names[lab["obj_id"]] for lab in read_scene_gt(scene)[image_id] if names.get(lab["obj_id"]) in before.classes]
        for label, perception, done in zip(labels, (before, after), runs or (None, None)):
            with PoseInitializer(perception, settings, renderer=renderer, cache_dir=cache_dir, runs=done) as init:
                results = init(rgb, depth, K, objects)
                overlay = pose_overlay(rgb, K, results, perception.models, init.renderer)
            rel = f"gallery/{k}_{label.replace(' ', '_')}.png"
            (Path(run_dir) / rel).parent.mkdir(parents=True, exist_ok=True)
            PILImage.fromarray(overlay).save(Path(run_dir) / rel)
            accepted = sum(r.accepted for r in results)
            gallery.append(Image(rel, f"{scene.name}/{image_id}, {label}: {accepted} of {len(results)} accepted"))
    section = Section(
        name="gallery", title="Held-out frames: estimated poses before and after fine-tuning", order=45,
        text=["Pose initialization (RGB-D filter, SDF refinement, the gate) with each set of networks on the same held-out images; "
              "outlines of the estimated poses, green where the gate accepted them."],
        images=gallery,
    )
    write_section(run_dir, section)
    return section


def mean_or_nan(values) -> float:
    values = [v for v in values if v is not None and np.isfinite(v)]
    return float(np.mean(values)) if values else float("nan")
