"""The oracle: ground truth of the simulated world, for evaluation, tests and benchmarks only.

No pipeline module may import this module or receive an :class:`Oracle`
(``tests/test_boundary.py`` enforces it). Everything the pipeline knows comes
through :mod:`selfpose.interfaces`.

The oracle answers for the world now (true object poses, true camera pose) and
for any recent captured :class:`~selfpose.interfaces.Frame` (the truth at the
moment of exposure: true camera pose, object poses, visible instance masks from
PyBullet's segmentation buffer of the true view, full silhouettes).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selfpose.geometry import invert, transform_points
from selfpose.interfaces import Frame
from selfpose.objects.model import ObjectModel
from selfpose.world.errors import FrameNotRecorded, WorldError
from selfpose.world.scene import CaptureRecord, Scene


@dataclass(frozen=True)
class ObjectIdentity:
    """Which object an instance is. ``instance_id`` is the value of its pixels in instance label images."""

    instance_id: int
    name: str
    model: ObjectModel


@dataclass(frozen=True)
class FrameTruth:
    """Ground truth of one captured frame.

    Attributes:
        frame_id: the frame's id.
        T_base_cam: (4, 4) true camera pose at exposure (the frame's own pose is the robot's belief).
        K: (3, 3) intrinsics.
        labels: (H, W) integer instance id of the visible surface at each pixel, 0 = not an object.
        T_base_obj, T_cam_obj: true (4, 4) object poses by instance id, base and camera frames.
        names: catalog names by instance id.
    """

    frame_id: int
    T_base_cam: np.ndarray
    K: np.ndarray
    labels: np.ndarray
    T_base_obj: dict[int, np.ndarray]
    T_cam_obj: dict[int, np.ndarray]
    names: dict[int, str]

    def mask(self, instance_id: int) -> np.ndarray:
        """(H, W) bool: the visible pixels of one instance."""
        return self.labels == instance_id

    def visible_ids(self) -> list[int]:
        """Instance ids with at least one visible pixel, ascending."""
        ids = np.unique(self.labels)
        return [int(i) for i in ids if i != 0]


class Oracle:
    """Ground truth of one simulated world. Hand it only to evaluation, tests and benchmarks."""

    def __init__(self, scene: Scene, camera, robot):
        self._scene = scene
        self._camera = camera
        self._robot = robot

    # -- the world now -------------------------------------------------------------------
    def objects(self) -> list[ObjectIdentity]:
        """Every object instance on the table, by ascending instance id."""
        return [ObjectIdentity(i, o.name, o.model) for i, o in sorted(self._scene.objects.items())]

    def identity(self, instance_id: int) -> ObjectIdentity:
        o = self._object(instance_id)
        return ObjectIdentity(instance_id, o.name, o.model)

    def T_base_obj(self, instance_id: int) -> np.ndarray:
        """True pose (4, 4) of an object in the robot base frame, now."""
        self._object(instance_id)
        return self._scene.object_pose(instance_id)

    def T_base_cam(self) -> np.ndarray:
        """True camera pose (4, 4) in the base frame, now (true joints, true mount)."""
        return self._camera._true_pose()

    def T_cam_obj(self, instance_id: int) -> np.ndarray:
        """True pose (4, 4) of an object in the camera frame, now."""
        return invert(self.T_base_cam()) @ self.T_base_obj(instance_id)

    def joint_positions(self) -> np.ndarray:
        """(7,) true arm joints, radians."""
        return self._scene.true_joint_positions()

    def T_hand_cam(self) -> np.ndarray:
        """True hand-eye transform (4, 4); the robot's calibrated one is ``robot.T_hand_cam``."""
        return self._camera._T_hand_cam.copy()

    # -- captured frames -----------------------------------------------------------------
    def truth(self, frame: Frame) -> FrameTruth:
        """Ground truth at the moment ``frame`` was exposed."""
        rec = self._record(frame)
        T_cam_base = invert(rec.T_base_cam)
        return FrameTruth(
            frame_id=rec.frame_id, T_base_cam=rec.T_base_cam.copy(), K=rec.K.copy(), labels=rec.labels.copy(),
            T_base_obj={i: T.copy() for i, T in rec.T_base_obj.items()},
            T_cam_obj={i: T_cam_base @ T for i, T in rec.T_base_obj.items()},
            names=dict(rec.names))

    def masks(self, frame: Frame) -> dict[int, np.ndarray]:
        """Visible instance masks of a frame: instance id → (H, W) bool, for instances with a visible pixel."""
        t = self.truth(frame)
        return {i: t.labels == i for i in t.visible_ids()}

    def full_mask(self, frame: Frame, instance_id: int) -> np.ndarray:
        """(H, W) bool silhouette of an instance in a frame, ignoring occlusion (BOP's ``mask``)."""
        import cv2

        rec = self._record(frame)
        if instance_id not in rec.T_base_obj:
            raise WorldError(f"instance {instance_id} was not in the scene when frame {frame.frame_id} was taken")
        model = self._scene_model(instance_id, rec)
        T_cam_obj = invert(rec.T_base_cam) @ rec.T_base_obj[instance_id]
        pts = transform_points(T_cam_obj, model.vertices)
        h, w = rec.labels.shape
        out = np.zeros((h, w), np.uint8)
        tris = model.faces[(pts[model.faces][..., 2] > 1e-3).all(axis=1)]
        if len(tris):
            uvw = pts @ rec.K.T
            uv = uvw[:, :2] / uvw[:, 2:3]
            tri_uv = uv[tris]
            # a closed mesh's silhouette is the union of its front faces; counter-clockwise seen from
            # outside turns clockwise in image coordinates (y down): a negative cross product
            e1, e2 = tri_uv[:, 1] - tri_uv[:, 0], tri_uv[:, 2] - tri_uv[:, 0]
            front = e1[:, 0] * e2[:, 1] - e1[:, 1] * e2[:, 0] <= 0
            # OpenCV fills every pixel a triangle's edge touches, a one-pixel ring around the
            # silhouette where a renderer samples pixel centres; filling at 4× and keeping the
            # pixels at least half covered follows the pixel-centre rule to a quarter pixel.
            ss, shift = 4, 4
            tri_uv = np.clip(tri_uv[front], -1e5, 1e5)
            corners = tri_uv.reshape(-1, 2)
            x0, y0 = np.maximum(np.floor(corners.min(axis=0)).astype(int), 0) if len(corners) else (0, 0)
            x1, y1 = np.minimum(np.ceil(corners.max(axis=0)).astype(int) + 1, (w, h)) if len(corners) else (0, 0)
            if x1 > x0 and y1 > y0:  # the silhouette's box within the image, at 4×
                fine = np.zeros(((y1 - y0) * ss, (x1 - x0) * ss), np.uint8)
                # pixel centres at integers: pixel x covers [x − ½, x + ½); sub-pixel j of it is centred at ss·x + j
                sub = (tri_uv - (x0, y0) + 0.5) * ss - 0.5
                for tri in np.round(sub * (1 << shift)).astype(np.int32):  # one by one: fillPoly would cancel overlaps
                    cv2.fillConvexPoly(fine, tri, 1, lineType=cv2.LINE_8, shift=shift)
                out[y0:y1, x0:x1] = fine.reshape(y1 - y0, ss, x1 - x0, ss).sum(axis=(1, 3)) * 2 >= ss * ss
        return out.astype(bool)

    # -- internals -------------------------------------------------------------------------
    def _object(self, instance_id: int):
        try:
            return self._scene.objects[instance_id]
        except KeyError:
            raise WorldError(f"no object instance {instance_id} on the table") from None

    def _scene_model(self, instance_id: int, rec: CaptureRecord) -> ObjectModel:
        if instance_id in self._scene.objects:
            return self._scene.objects[instance_id].model
        for o in self._scene.removed.values():
            if o.instance_id == instance_id:
                return o.model
        raise WorldError(f"instance {instance_id} ({rec.names.get(instance_id)}) is no longer known")

    def _record(self, frame: Frame) -> CaptureRecord:
        rec = self._scene.captures.get(frame.frame_id)
        if rec is None or abs(rec.timestamp - frame.timestamp) > 1e-9 or rec.labels.shape != frame.depth.shape:
            raise FrameNotRecorded(
                f"frame {frame.frame_id} is not a recent capture of this world "
                f"(the oracle keeps the last {self._scene.config.oracle_history})")
        return rec
