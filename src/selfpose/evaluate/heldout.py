"""The held-out test set: scenes of the simulated cell labelled with the world's truth, never trained on.

:func:`make_heldout` puts out clutter scenes with fixed seeds (another seed
range than collection uses), takes views along the collection's sweep, and
writes them as a BOP dataset whose labels are the oracle's true poses (masks
rendered from them, as for collected data). It is made once per run and scored
after every round:

- :func:`score_segmentation`: per-pixel F1 per object (the paper's Table I);
- :func:`score_poses`: pose initialization on every image, ADD and ADD-S of
  each object before and after SDF refinement, and time per object (the pose
  figure).

Evaluation only: nothing in the pipeline imports this module.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from selfpose.data.bop import dataset_scenes, object_names, read_image, read_mask, read_scene_gt
from selfpose.data.bop_writer import BopWriter
from selfpose.evaluate.estimation import pose_errors
from selfpose.evaluate.perception import SegmentationScore
from selfpose.evaluate.pose_metrics import auc

#: seeds of held-out scenes start here, far from the seeds collection draws its setups from
HELDOUT_SEED = 100_000
DONE_MARK = ".heldout-complete"


@dataclass(frozen=True)
class HeldoutSettings:
    scenes: int = 4
    objects_per_scene: int = 3  # drawn from the objects, per scene
    views_per_scene: int = 4  # spread over the collection sweep
    seed: int = HELDOUT_SEED


def make_heldout(root: str | Path, objects: Sequence[str], catalog, settings: HeldoutSettings = HeldoutSettings(), *,
                 cache_dir=None, renderer=None, progress: Callable[[str], None] | None = None, world_config=None, always: str | None = None) -> Path:
    """Write the held-out set to ``root`` (once: a finished set is reused); returns ``root``.

    ``world_config``: the cell's :class:`~selfpose.world.config.WorldConfig` (its seed is replaced by the held-out seed).
    ``always``: one of ``objects`` that every scene holds (the object ``selfpose learn`` teaches), the others drawn beside it.
    """
    from dataclasses import replace

    from selfpose.collect.waypoints import DEFAULT_POLICY, reachable_views
    from selfpose.world.config import WorldConfig
    from selfpose.world.factory import make_world

    root = Path(root)
    if (root / DONE_MARK).is_file():
        return root
    objects = list(objects)
    models = {n: catalog.get(n) for n in objects}
    config = replace(world_config, seed=settings.seed) if world_config is not None else WorldConfig(seed=settings.seed)
    with make_world(config, catalog, cache_dir) as world, BopWriter(root, models, renderer=renderer) as writer:
        start = len(writer.completed_scenes())
        for k in range(start, settings.scenes):
            rng = np.random.default_rng((settings.seed, k))
            if always is None:
                names = rng.choice(objects, size=min(settings.objects_per_scene, len(objects)), replace=False).tolist()
            else:
                others = [n for n in objects if n != always]
                names = [always, *rng.choice(others, size=min(settings.objects_per_scene - 1, len(others)), replace=False).tolist()]
            names = sorted(names, key=objects.index)
            world.workspace.clear()  # present() adds to what stands on the table
            world.workspace.present(names=names, seed=settings.seed + k)
            sweep = DEFAULT_POLICY.sweep(world.workspace.centre)
            picks = [sweep[int(i)] for i in np.linspace(0, len(sweep) - 1, settings.views_per_scene).round()]
            views, _ = reachable_views(world.robot, picks, world.robot.joint_positions())
            with writer.begin_scene() as scene:
                for view in views:
                    world.robot.move_to_joints(view.joints)
                    frame = world.camera.capture()
                    truth = world.oracle.truth(frame)
                    labels = [(truth.names[i], truth.T_cam_obj[i]) for i in truth.visible_ids() if truth.names[i] in models]
                    scene.add_image(frame.rgb, frame.depth, frame.K, truth.T_base_cam, labels)
            if progress:
                progress(f"held-out scene {k + 1}/{settings.scenes}: {', '.join(names)}, {len(views)} views")
    (root / DONE_MARK).write_text("complete\n")
    return root


def heldout_images(root: str | Path) -> list[tuple[Path, int]]:
    return [(scene, image_id) for scene in dataset_scenes(root) for image_id in sorted(read_scene_gt(scene))]


def spread(items: Sequence, limit: int | None) -> list:
    """``limit`` of ``items`` evenly spaced over them, first and last included (all of them when ``limit`` is None or not smaller)."""
    items = list(items)
    if limit is None or limit >= len(items):
        return items
    if limit <= 0:
        return []
    return [items[int(round(k))] for k in np.linspace(0, len(items) - 1, limit)]


def truth_labels(scene: Path, image_id: int, labels: list[dict], names: dict[int, str], classes: Sequence[str], shape) -> np.ndarray:
    """(H, W) class map of an image from its visible masks (objects outside ``classes`` count as background)."""
    out = np.zeros(shape, np.int64)
    for k, label in enumerate(labels):
        name = names.get(label["obj_id"])
        if name in classes:
            out[read_mask(scene, image_id, k, visible=True)] = list(classes).index(name) + 1
    return out


def score_segmentation(perception, root: str | Path, classes: Sequence[str] | None = None) -> SegmentationScore:
    """Per-pixel F1 of ``perception``'s segmentation on every held-out image (at the images' resolution).

    ``classes`` (default: the network's own) are the objects scored, in the score's order: an
    object the network has no class for scores F1 0 where it appears (``selfpose learn``'s before).
    """
    from selfpose.perception.detector import ObjectDetector

    detector = ObjectDetector(perception.segmentation, perception.classes, perception.image_size)
    names = object_names(root)
    classes = list(perception.classes if classes is None else classes)
    to_scored = np.array([0, *[classes.index(n) + 1 if n in classes else 0 for n in perception.classes]], np.int64)  # network label → scored label
    score = SegmentationScore(classes)
    for k, scene in enumerate(dataset_scenes(root)):
        gt = read_scene_gt(scene)
        for image_id in sorted(gt):
            rgb, depth, _ = read_image(scene, image_id)
            pred = to_scored[detector(rgb, depth).labels]
            score.add(pred, truth_labels(scene, image_id, gt[image_id], names, classes, depth.shape), group=k)
    return score


@dataclass
class PoseRecord:
    """One object in one held-out image: errors (m) after and before refinement, time, the gate's verdict."""

    name: str
    image: str
    add_m: float
    add_s_m: float
    add_filter_m: float
    add_s_filter_m: float
    time_s: float
    accepted: bool


@dataclass
class PoseScores:
    records: list[PoseRecord] = field(default_factory=list)

    def objects(self) -> list[str]:
        return sorted({r.name for r in self.records})

    def auc(self, metric: str = "add_s_m", name: str | None = None) -> float:
        """Area under the accuracy–threshold curve up to 10 cm of ``metric`` (an attribute of PoseRecord)."""
        errs = [getattr(r, metric) for r in self.records if name is None or r.name == name]
        return auc(errs) if errs else float("nan")

    def mean_auc(self, metric: str = "add_s_m") -> float:
        """Mean over objects of their AUC (the paper's and PoseCNN's mean)."""
        vals = [self.auc(metric, n) for n in self.objects()]
        return float(np.mean(vals)) if vals else float("nan")

    def mean_time(self, name: str | None = None) -> float:
        t = [r.time_s for r in self.records if name is None or r.name == name]
        return float(np.mean(t)) if t else float("nan")


def score_poses(perception, root: str | Path, settings, *, renderer=None, cache_dir=None, limit: int | None = None,
                progress: Callable[[int, int], None] | None = None, estimator=None, only: Sequence[str] | None = None, runs=None) -> PoseScores:
    """Initialize every labelled object of every held-out image (``settings``: InitSettings) and score it against the truth.

    ``limit`` images are taken evenly spaced over the held-out scenes (:func:`spread`), so a short figure still sees every scene.
    ``estimator`` (a context manager called as ``(rgb, depth, K, names)``, e.g. a
    :class:`~selfpose.estimation.posecnn.PoseCNNEstimator`) replaces the particle
    filter's loop of ``settings``; it is closed at the end. ``only``: initialize and score just
    these objects (the particle filter's loop; the others on the table are named as present, so
    their segmented pixels are explained). ``runs``: a :class:`~selfpose.estimation.initialization.FilterRuns`
    of ``perception`` shared with other scorings of the same images (the same poses, without running a filter twice).
    """
    from selfpose.estimation.initialization import PoseInitializer

    names = object_names(root)
    images = spread(heldout_images(root), limit)
    scores = PoseScores()
    with estimator if estimator is not None else PoseInitializer(perception, settings, renderer=renderer, cache_dir=cache_dir, runs=runs) as init:
        for i, (scene, image_id) in enumerate(images):
            labels = read_scene_gt(scene)[image_id]
            truth = {names[lab["obj_id"]]: lab["T_cam_obj"] for lab in labels if names.get(lab["obj_id"]) in perception.objects}
            rgb, depth, K = read_image(scene, image_id)
            t0 = time.perf_counter()
            if only is None:
                results = init(rgb, depth, K, list(truth))
            else:
                results = init(rgb, depth, K, [n for n in truth if n in only], also_present=[n for n in truth if n not in only])
            elapsed = time.perf_counter() - t0
            for r in results:
                model = perception.models[r.name]
                after = pose_errors(r.T_cam_obj, truth[r.name], model)
                before = pose_errors(r.T_filter if r.T_filter is not None else r.T_cam_obj, truth[r.name], model)
                scores.records.append(PoseRecord(r.name, f"{scene.name}/{image_id}", after.add_m, after.add_s_m, before.add_m, before.add_s_m,
                                                 r.total_time if r.total_time > 0 else elapsed / max(len(results), 1), r.accepted))
            if progress:
                progress(i + 1, len(images))
    return scores
