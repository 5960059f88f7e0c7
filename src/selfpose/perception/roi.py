"""Regions of interest with a fixed metric extent, cut out by a perspective warp.

An object's RoI is the image of a *virtual camera* at the real camera's centre,
rotated to look straight at the object centre (u, v) and with a focal length
chosen so that ``side_m`` metres at depth z fill ``size`` pixels. The RoI's
pixel size in the original image therefore follows depth (side_m · f / z), and
the object appears in it as it would on the optical axis: exactly what the
codebook renders. The rotation seen in the RoI is ``R_virt_obj = R_cam_virtᵀ · R_cam_obj``.
"""

from __future__ import annotations

import cv2
import numpy as np

from selfpose.geometry import intrinsics
from selfpose.rotations import rotation_between

ROI_MARGIN = 1.2  # RoI side = ROI_MARGIN × object diameter: room for in-plane rotation of the codebook images


def roi_side(diameter_m: float) -> float:
    """Metric side length (m) of an object's RoI."""
    return ROI_MARGIN * float(diameter_m)


def roi_intrinsics(size: int, side_m: float, depth_m: float) -> np.ndarray:
    """K (3, 3) of the virtual RoI camera: ``side_m`` at ``depth_m`` fills ``size`` pixels."""
    f = size * depth_m / side_m
    c = (size - 1) / 2.0
    return intrinsics(f, f, c, c)


def ray_rotation(K: np.ndarray, u: float, v: float) -> np.ndarray:
    """R_cam_virt (3, 3): the smallest rotation taking the optical axis to the ray through pixel (u, v)."""
    d = np.linalg.solve(np.asarray(K, dtype=np.float64), np.array([u, v, 1.0]))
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
    H = roi_homography(K, u, v, depth_m, side_m, size)
    flags = cv2.INTER_NEAREST if nearest else cv2.INTER_LINEAR
    return cv2.warpPerspective(image, H, (size, size), flags=flags, borderMode=cv2.BORDER_CONSTANT, borderValue=0)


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
    if mask.shape != image.shape[:2]:
        raise ValueError(f"mask shape {mask.shape} differs from the image's {image.shape[:2]}")
    roi = crop_roi(image, K, u, v, depth_m, side_m, size)
    inside = crop_roi(mask.astype(np.uint8), K, u, v, depth_m, side_m, size, nearest=True) > 0
    roi[~inside] = 0
    return roi
