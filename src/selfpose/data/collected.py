"""A collected BOP dataset served as training data: the robot's self-made labels as targets.

Two views of the same frames, beside the synthetic ones (:mod:`selfpose.data.synthetic`,
:mod:`selfpose.data.roi_views`):

- :class:`CollectedScenes` serves whole images as :class:`~selfpose.data.synthetic.SceneSample`
  at the segmentation network's size: class and instance maps from the saved
  visible masks, centres and depths from the labels. A pixel no label explains
  is background only where its depth places it on the table or below (base-frame
  height under ``table_margin_m``; the robot base frame has the table top at
  z = 0); pixels above the table that no label explains are :data:`IGNORE`,
  not called background. A pixel without depth is background where nothing
  unexplained stands above the table within ``void_margin_px`` of it (the void
  past the table's edge, which a fine-tuned network otherwise learns to call an
  object), else :data:`IGNORE` (a dropout on something no label explains).
- :func:`label_records` lists one object's labels (image, pose, visible share)
  for the auto-encoders' fine-tuning (:mod:`selfpose.train.finetune` cuts their RoIs).

:func:`select_scenes` picks a fixed share of a dataset's scenes (the paper's
"+20 % … +100 % real"), :func:`scenes_hash` names a selection by its content.
"""

from __future__ import annotations

import hashlib
import math
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from selfpose.data.bop import SCENE_CAMERA, SCENE_GT, dataset_scenes, object_names, read_image, read_mask, read_scene_camera, read_scene_gt, read_scene_gt_info
from selfpose.data.synthetic import SceneObject, SceneSample
from selfpose.geometry import backproject, transform_points
from selfpose.perception.segmentation import IGNORE_LABEL

#: label of pixels the losses skip: nothing explains them and the depth cannot place them
IGNORE = IGNORE_LABEL


@dataclass(frozen=True)
class ImageRef:
    """One image of a collected dataset: its scene folder and image id."""

    scene: Path
    image_id: int


def select_scenes(root: str | Path, fraction: float = 1.0, seed: int = 0) -> list[Path]:
    """The first ``⌈fraction · n⌉`` of the dataset's ``n`` scenes in a fixed shuffled order (by ``seed``).

    Shares taken with one seed are nested: the 20 % selection is part of the 40 % one.
    """
    if not 0.0 < fraction <= 1.0:
        raise ValueError(f"fraction must be in (0, 1], got {fraction}")
    scenes = dataset_scenes(root)
    order = np.random.default_rng(seed).permutation(len(scenes))
    keep = sorted(order[: math.ceil(fraction * len(scenes))])
    return [scenes[i] for i in keep]


def scenes_hash(scenes: Sequence[str | Path]) -> str:
    """16 hex digits over the labels and cameras of ``scenes`` (what a network trained on them depends on)."""
    h = hashlib.sha256()
    for scene in sorted(Path(s) for s in scenes):
        for name in (SCENE_GT, SCENE_CAMERA):
            h.update((scene / name).read_bytes())
    return h.hexdigest()[:16]


def image_refs(scenes: Sequence[str | Path]) -> list[ImageRef]:
    return [ImageRef(Path(s), i) for s in scenes for i in read_scene_camera(s)]


def _root_of(scene: Path) -> Path:
    return scene.parent.parent  # <root>/<split>/<scene>


class CollectedScenes:
    """The images of collected ``scenes`` as segmentation training samples at ``image_size`` (W, H).

    ``classes`` are the network's object names (label i + 1 is ``classes[i]``);
    labels of other objects become :data:`IGNORE` pixels. ``sample(i)`` is
    image ``i`` (modulo the count); samples are decoded once and kept.
    """

    def __init__(self, scenes: Sequence[str | Path], classes: Sequence[str], image_size: tuple[int, int], table_margin_m: float = 0.01,
                 void_margin_px: int = 16):
        self.refs = image_refs(scenes)
        if not self.refs:
            raise ValueError("no images in the selected scenes")
        self.classes = list(classes)
        self.image_size = (int(image_size[0]), int(image_size[1]))
        self.table_margin_m = float(table_margin_m)
        self.void_margin_px = int(void_margin_px)
        self._names = {root: object_names(root) for root in {_root_of(r.scene) for r in self.refs}}
        self._gt: dict[Path, dict] = {}
        self._info: dict[Path, dict] = {}
        self._cameras: dict[Path, dict] = {}
        self._samples: dict[int, SceneSample] = {}

    def __len__(self) -> int:
        return len(self.refs)

    def sample(self, index: int, visibility: bool = True) -> SceneSample:
        i = int(index) % len(self.refs)
        if i not in self._samples:
            self._samples[i] = self._load(self.refs[i])
        return self._samples[i]

    def _scene(self, scene: Path) -> tuple[dict, dict, dict]:
        if scene not in self._gt:
            self._gt[scene] = read_scene_gt(scene)
            self._info[scene] = read_scene_gt_info(scene)
            self._cameras[scene] = read_scene_camera(scene)
        return self._gt[scene], self._info[scene], self._cameras[scene]

    def _load(self, ref: ImageRef) -> SceneSample:
        gt, info, cameras = self._scene(ref.scene)
        names = self._names[_root_of(ref.scene)]
        rgb, depth, K = read_image(ref.scene, ref.image_id)
        h, w = depth.shape
        labels = np.zeros((h, w), np.int64)
        instances = np.zeros((h, w), np.int64)
        explained = np.zeros((h, w), bool)
        objects = []
        for k, label in enumerate(gt.get(ref.image_id, [])):
            mask = read_mask(ref.scene, ref.image_id, k, visible=True)
            explained |= mask
            name = names.get(label["obj_id"], "")
            if name not in self.classes:
                labels[mask] = IGNORE
                continue
            cls = self.classes.index(name) + 1
            labels[mask] = cls
            instances[mask] = len(objects) + 1
            T = label["T_cam_obj"]
            u, v, z = K @ T[:3, 3]
            recs = info.get(ref.image_id, [])
            visib = float(recs[k].get("visib_fract", 1.0)) if k < len(recs) else 1.0
            objects.append(SceneObject(name, cls, T, (float(u / z), float(v / z)), visib, int(mask.sum())))
        labels[~explained & ~self._background(depth, K, cameras[ref.image_id].get("T_world_cam"), explained)] = IGNORE
        return self._resized(rgb, depth, labels, instances, K, objects)

    def _background(self, depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray | None, explained: np.ndarray) -> np.ndarray:
        """(H, W) bool: what no label explains is background here.

        Pixels whose depth places them on the table or below it, and pixels without
        depth farther than ``void_margin_px`` from anything unexplained above the
        table. Without a camera pose: every measured pixel, no unmeasured one.
        """
        valid = depth > 0
        if T_base_cam is None:
            return valid
        heights = np.full(depth.shape, np.inf)
        heights[valid] = transform_points(T_base_cam, backproject(depth.astype(np.float64), K)[valid])[:, 2]
        below = heights < self.table_margin_m
        standing = valid & ~below & ~explained
        if not standing.any():
            return below | ~valid
        distance = cv2.distanceTransform((~standing).astype(np.uint8), cv2.DIST_L2, 5)
        return below | (~valid & (distance > self.void_margin_px))

    def _resized(self, rgb, depth, labels, instances, K, objects) -> SceneSample:
        w, h = self.image_size
        H, W = depth.shape
        if (W, H) == (w, h):
            return SceneSample(rgb, depth, labels, instances, K, objects)
        sx, sy = w / W, h / H
        K_small = K.copy()
        K_small[0] *= sx
        K_small[1] *= sy
        K_small[0, 2] = (K[0, 2] + 0.5) * sx - 0.5  # pixel centres: u_small = (u + 0.5) · s − 0.5
        K_small[1, 2] = (K[1, 2] + 0.5) * sy - 0.5
        small = [
            SceneObject(o.name, o.label, o.T_cam_obj, ((o.center[0] + 0.5) * sx - 0.5, (o.center[1] + 0.5) * sy - 0.5), o.visible_fraction, o.pixels)
            for o in objects
        ]
        return SceneSample(
            rgb=cv2.resize(rgb, (w, h), interpolation=cv2.INTER_AREA),
            depth=cv2.resize(depth, (w, h), interpolation=cv2.INTER_NEAREST),
            labels=cv2.resize(labels.astype(np.int32), (w, h), interpolation=cv2.INTER_NEAREST).astype(np.int64),
            instances=cv2.resize(instances.astype(np.int32), (w, h), interpolation=cv2.INTER_NEAREST).astype(np.int64),
            K=K_small,
            objects=small,
        )


@dataclass(frozen=True)
class LabelRecord:
    """One saved label: where it is (scene, image, index in ``scene_gt``), its pose, its visible share."""

    scene: Path
    image_id: int
    index: int
    T_cam_obj: np.ndarray
    visib_fract: float


def label_records(scenes: Sequence[str | Path], name: str) -> list[LabelRecord]:
    """Every label of object ``name`` in ``scenes``, in scene and image order."""
    out = []
    names_by_root: dict[Path, dict[int, str]] = {}
    for scene in (Path(s) for s in scenes):
        root = _root_of(scene)
        names = names_by_root.setdefault(root, object_names(root))
        info = read_scene_gt_info(scene)
        for image_id, labels in read_scene_gt(scene).items():
            recs = info.get(image_id, [])
            for k, label in enumerate(labels):
                if names.get(label["obj_id"]) == name:
                    visib = float(recs[k].get("visib_fract", 1.0)) if k < len(recs) else 1.0
                    out.append(LabelRecord(scene, image_id, k, label["T_cam_obj"], visib))
    return out
