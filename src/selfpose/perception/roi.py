"""Regions of interest with a fixed metric extent, cut out by a perspective warp.

An object's RoI is the image of a *virtual camera* at the real camera's centre,
rotated to look straight at the object centre (u, v) and with a focal length
chosen so that ``side_m`` metres at depth z fill ``size`` pixels. The RoI's
pixel size in the original image therefore follows depth (side_m · f / z), and
the object appears in it as it would on the optical axis: exactly what the
codebook renders. The rotation seen in the RoI is ``R_virt_obj = R_cam_virtᵀ · R_cam_obj``.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from selfpose.geometry import intrinsics, make_transform
from selfpose.render.lights import Lighting
from selfpose.rotations import rotation_between

CLEAN_LIGHTING = Lighting()  # the renderer's default, headlight plus ambient: codebook views and auto-encoder targets
ROI_MARGIN = 1.2  # RoI side = ROI_MARGIN × object diameter: room for in-plane rotation of the codebook images


def roi_side(diameter_m: float) -> float:
    """Metric side length (m) of an object's RoI."""
    return ROI_MARGIN * float(diameter_m)


def roi_intrinsics(size: int, side_m: float, depth_m: float) -> np.ndarray:
    """K (3, 3) of the virtual RoI camera: ``side_m`` at ``depth_m`` fills ``size`` pixels."""
    f = size * depth_m / side_m
    c = (size - 1) / 2.0
    return intrinsics(f, f, c, c)


def ray_rotation(K: np.ndarray, u, v) -> np.ndarray:
    """R_cam_virt (..., 3, 3): the smallest rotation taking the optical axis to the ray through pixel (u, v) (scalars or arrays)."""
    K = np.asarray(K, dtype=np.float64)
    u, v = np.broadcast_arrays(np.asarray(u, dtype=np.float64), np.asarray(v, dtype=np.float64))
    d = np.stack([(u - K[0, 2]) / K[0, 0], (v - K[1, 2]) / K[1, 1], np.ones_like(u)], axis=-1)
    return rotation_between(np.array([0.0, 0.0, 1.0]), d)


def roi_homography(K: np.ndarray, u: float, v: float, depth_m: float, side_m: float, size: int) -> np.ndarray:
    """H (3, 3) mapping image pixels to RoI pixels."""
    K = np.asarray(K, dtype=np.float64)
    R = ray_rotation(K, u, v)
    return roi_intrinsics(size, side_m, depth_m) @ R.T @ np.linalg.inv(K)


def crop_roi(
    image: np.ndarray,
    K: np.ndarray,
    u: float,
    v: float,
    depth_m: float,
    side_m: float,
    size: int,
    nearest: bool = False,
) -> np.ndarray:
    """Cut the RoI of an object centred at (u, v) and depth ``depth_m`` out of ``image`` (H, W[, C]).

    Returns (size, size[, C]) of the image's dtype; outside the image is 0.
    ``nearest`` uses nearest-neighbour sampling (for masks and depth).
    """
    return _warp(image, roi_homography(K, u, v, depth_m, side_m, size), size, nearest)


def crop_rois(image: np.ndarray, K: np.ndarray, uvz: np.ndarray, side_m: float, size: int) -> np.ndarray:
    """RoIs (N, size, size, C) for N particles/centres ``uvz`` (N, 3) = (u px, v px, z m)."""
    return np.stack([crop_roi(image, K, u, v, z, side_m, size) for u, v, z in np.asarray(uvz, dtype=np.float64)])


def crop_masked_roi(
    image: np.ndarray,
    mask: np.ndarray,
    K: np.ndarray,
    u: float,
    v: float,
    depth_m: float,
    side_m: float,
    size: int,
) -> np.ndarray:
    """The RoI of :func:`crop_roi` with every pixel outside ``mask`` (H, W) bool set to 0.

    This is what masked auto-encoders take (:mod:`selfpose.data.roi_views`):
    ``mask`` is the object's segmentation (the network's, in the pipeline).
    """
    return _masked_warp(image, mask, roi_homography(K, u, v, depth_m, side_m, size), size)


def _warp(image: np.ndarray, H: np.ndarray, size: int, nearest: bool = False) -> np.ndarray:
    """``image`` warped by the homography ``H`` into a (size, size) RoI, 0 outside the image."""
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpPerspective(image, H, (size, size), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


def _masked_warp(image: np.ndarray, mask: np.ndarray, H: np.ndarray, size: int) -> np.ndarray:
    """:func:`_warp` of ``image`` with every RoI pixel outside ``mask`` (H, W) bool, warped the same way (nearest), set to 0."""
    if mask.shape != image.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} differs from the image's {image.shape[:2]}")
    roi = _warp(image, H, size)
    flat = mask.view(np.uint8) if mask.dtype == bool else mask.astype(np.uint8)  # a bool is a byte of 0 or 1: no copy
    roi[~(_warp(flat, H, size, nearest=True) > 0)] = 0
    return roi


def ray_distance(K: np.ndarray, u: np.ndarray, v: np.ndarray, z: np.ndarray) -> np.ndarray:
    """Distance (...) in metres from the camera centre to the point at pixel (u, v) and camera-frame depth z.

    The RoI camera looks along that ray, so this (not z) is the depth the RoI is cut at:
    off the optical axis it is larger than z by 1/cos of the ray's angle.
    """
    K = np.asarray(K, dtype=np.float64)
    x = (np.asarray(u, dtype=np.float64) - K[0, 2]) / K[0, 0]
    y = (np.asarray(v, dtype=np.float64) - K[1, 2]) / K[1, 1]
    return np.asarray(z, dtype=np.float64) * np.sqrt(x * x + y * y + 1.0)


def camera_rotation(K: np.ndarray, u: float, v: float, R_roi_obj: np.ndarray) -> np.ndarray:
    """``R_cam_obj`` (..., 3, 3) of an object seen in the RoI at (u, v) with rotation ``R_roi_obj`` (..., 3, 3)."""
    return ray_rotation(K, u, v) @ np.asarray(R_roi_obj, dtype=np.float64)


def roi_rotation(K: np.ndarray, u: float, v: float, R_cam_obj: np.ndarray) -> np.ndarray:
    """``R_roi_obj`` (..., 3, 3): how an object at (u, v) with ``R_cam_obj`` appears in its RoI (inverse of :func:`camera_rotation`)."""
    return ray_rotation(K, u, v).T @ np.asarray(R_cam_obj, dtype=np.float64)


def pose_from_roi(K: np.ndarray, u: float, v: float, z: float, R_roi_obj: np.ndarray) -> np.ndarray:
    """``T_cam_obj`` (4, 4), metres: the object centred at pixel (u, v), camera-frame depth ``z``, RoI rotation ``R_roi_obj``.

    This is "pose from a RoI code": with ``R_roi_obj = codebook.grid.rotations(best)``
    it turns a codebook match at a particle (u, v, z) into a 6D pose.
    """
    K = np.asarray(K, dtype=np.float64)
    t = z * np.linalg.solve(K, np.array([u, v, 1.0]))
    return make_transform(camera_rotation(K, u, v, R_roi_obj), t)


def roi_tensor(images: np.ndarray):
    """Auto-encoder input (N, 3, S, S) float32 tensor in [0, 1] from uint8 RoIs (N, S, S, 3)."""
    import torch

    return torch.from_numpy(np.ascontiguousarray(images)).permute(0, 3, 1, 2).float().div(255.0)


@dataclass(frozen=True)
class RoiCamera:
    """The one definition of an object's RoI camera, shared by training views, codebooks and the particle filter.

    ``size`` pixels square, ``side_m`` metres across at ``render_depth`` metres
    (the object rendered on the optical axis at that distance, under
    :data:`CLEAN_LIGHTING`, is what the codebook holds). A drift between the
    camera the auto-encoder was trained with and the one the filter cuts RoIs
    with would silently break matching, hence one class.
    """

    size: int
    side_m: float
    render_depth: float

    @classmethod
    def for_object(cls, diameter_m: float, size: int, render_depth: float) -> RoiCamera:
        return cls(int(size), roi_side(diameter_m), float(render_depth))

    @property
    def K(self) -> np.ndarray:
        """Intrinsics (3, 3) of RoI images rendered at the render depth."""
        return roi_intrinsics(self.size, self.side_m, self.render_depth)

    def on_axis(self, R_roi_obj: np.ndarray) -> np.ndarray:
        """``T_roi_obj`` (N, 4, 4): rotations (N, 3, 3) placed on the optical axis at the render depth."""
        R = np.asarray(R_roi_obj, dtype=np.float64)
        return make_transform(R, np.tile([0.0, 0.0, self.render_depth], (len(R), 1)))

    def crop(self, image: np.ndarray, K: np.ndarray, u: float, v: float, z: float, mask: np.ndarray | None = None, nearest: bool = False) -> np.ndarray:
        """The RoI (S, S[, C]) of an object centred at pixel (u, v) with camera-frame depth ``z`` metres.

        With ``mask`` (H, W) bool, pixels outside it are 0 (the masked input the auto-encoders take).
        """
        dist = float(ray_distance(K, u, v, z))
        if mask is None:
            return crop_roi(image, K, u, v, dist, self.side_m, self.size, nearest=nearest)
        return crop_masked_roi(image, mask, K, u, v, dist, self.side_m, self.size)

    def crops(self, K: np.ndarray, u: float, v: float, z: float, *images: tuple[np.ndarray, np.ndarray | None]) -> list[np.ndarray]:
        """:meth:`crop` of several ``(image, mask or None)`` at one centre: the same RoIs, the homography computed once."""
        H = roi_homography(K, u, v, float(ray_distance(K, u, v, z)), self.side_m, self.size)
        return [_warp(image, H, self.size) if mask is None else _masked_warp(image, mask, H, self.size) for image, mask in images]

    def homographies(self, K: np.ndarray, uvz: np.ndarray) -> np.ndarray:
        """H (N, 3, 3) mapping image pixels to the RoI pixels of N particles ``uvz`` (N, 3) = (u px, v px, z m)."""
        K = np.asarray(K, dtype=np.float64)
        uvz = np.asarray(uvz, dtype=np.float64).reshape(-1, 3)
        R = ray_rotation(K, uvz[:, 0], uvz[:, 1])
        dist = ray_distance(K, uvz[:, 0], uvz[:, 1], uvz[:, 2])
        f = self.size * dist / self.side_m
        c = (self.size - 1) / 2.0
        K_roi = np.zeros((len(uvz), 3, 3))
        K_roi[:, 0, 0] = K_roi[:, 1, 1] = f
        K_roi[:, :2, 2] = c
        K_roi[:, 2, 2] = 1.0
        return K_roi @ np.swapaxes(R, -1, -2) @ np.linalg.inv(K)

    def crop_many(self, image: np.ndarray, K: np.ndarray, uvz: np.ndarray, nearest: bool = False) -> np.ndarray:
        """RoIs (N, S, S[, C]) of ``image`` (H, W[, C]) for N particles ``uvz`` (N, 3) = (u px, v px, z m); 0 outside the image.

        The same pixels as :meth:`crop` one by one, with the homographies computed at once.
        """
        Hs = self.homographies(K, uvz)
        out = np.empty((len(Hs), self.size, self.size) + image.shape[2:], image.dtype)
        for i, H in enumerate(Hs):
            out[i] = _warp(image, H, self.size, nearest)
        return out
