"""Objects the segmentation network has no class for, found from depth alone.

An object added to the catalog after the segmentation network was trained has
an auto-encoder and a codebook but no class (:attr:`PerceptionModels.unsegmented`).
Where it stands on a table its pixels are still known without a class: what
rises above the table's plane that no segmented object on the table explains.
:func:`unexplained_masks` cuts that region into connected blobs and gives each
such object one (and the others, to try next), the initializer then searches its pose globally over its
codebook within the blob, and the gate's depth vouch judges it (the colour
check cannot: the networks never saw its look).

The table's plane is fitted to the frame's depth (:func:`fit_plane`: the plane
most valid pixels lie on), near the plane the caller knows where it knows one
(forward kinematics and the workspace, :func:`~selfpose.estimation.evaluation.table_plane`):
that one is off by the hand-eye calibration's error, millimetres across the view,
so that half a table could rise above a 5 mm clearance.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from selfpose.geometry import backproject


def above_plane(depth: np.ndarray, K: np.ndarray, plane: np.ndarray, clearance_m: float = 0.005) -> np.ndarray:
    """(H, W) bool: pixels whose measured point lies more than ``clearance_m`` above ``plane`` (4,) (n, d in the camera's frame): what stands on the table."""
    p = backproject(depth, K)
    return (depth > 0) & (p @ plane[:3] + plane[3] > clearance_m)


def fit_plane(depth: np.ndarray, K: np.ndarray, *, near: np.ndarray | None = None, band_m: float = 0.03, inlier_m: float = 0.005,
              iterations: int = 200, samples: int = 4000, seed: int = 0) -> np.ndarray | None:
    """The plane (n, d) (4,) in the camera's frame that most valid depth pixels lie on (RANSAC, then least squares), its normal towards the camera.

    ``near``: a plane known roughly (the table by forward kinematics, whose hand-eye
    error tilts it by about 0.01 rad: 5 mm across the view, as much as an object's
    clearance): only the points within ``band_m`` of it are fitted, so that the
    table's own measured plane is found and not a large box's face.
    None where fewer than 100 pixels have depth (near the given plane). A tabletop frame's largest plane is the table.
    """
    points = backproject(depth, K).reshape(-1, 3)
    ok = depth.reshape(-1) > 0
    if near is not None:
        ok &= np.abs(points @ near[:3] + near[3]) < band_m
    valid = np.flatnonzero(ok)
    if len(valid) < 100:
        return None
    rng = np.random.default_rng(seed)
    points = points[rng.choice(valid, size=min(samples, len(valid)), replace=False)]
    best, best_count = None, -1
    for _ in range(iterations):
        a, b, c = points[rng.choice(len(points), 3, replace=False)]
        n = np.cross(b - a, c - a)
        norm = np.linalg.norm(n)
        if norm < 1e-9:
            continue
        n /= norm
        count = int((np.abs(points @ n - n @ a) < inlier_m).sum())
        if count > best_count:
            best, best_count = (n, -float(n @ a)), count
    if best is None:
        return None
    n, d = best
    inliers = points[np.abs(points @ n + d) < inlier_m]
    centre = inliers.mean(axis=0)
    n = np.linalg.svd(inliers - centre, full_matrices=False)[2][-1]  # least squares over the inliers
    d = -float(n @ centre)
    if d < 0:  # the camera (the origin) on the positive side: "above" points towards it
        n, d = -n, -d
    return np.append(n, d)


def unexplained_masks(names: Sequence[str], above: np.ndarray, explained: np.ndarray, diameters: Mapping[str, float], *,
                      min_pixels: int = 40, margin_px: int = 2, alternatives: int = 1, min_alternative_share: float = 0.0,
                      depth: np.ndarray | None = None, focal_px: float | None = None,
                      smallest_face_m2: Mapping[str, float] | None = None) -> dict[str, list[np.ndarray]]:
    """Per object of ``names`` (no segmentation class), its candidate pixels: connected blobs of what stands on the table (``above``) that no known object explains.

    ``explained`` (H, W) bool: pixels of the other objects on the table (grown by
    ``margin_px`` so that their outlines leave no strips). Blobs smaller than
    ``min_pixels`` are dropped; the largest blobs go to the largest objects (by
    diameter), one each, and each object's list goes on with the other blobs by size,
    ``alternatives`` in all: what stands there may be a known object the
    segmentation missed, so the initializer tries the next. With ``depth`` (H, W)
    metres, ``focal_px`` and each object's ``smallest_face_m2`` (the product of its
    two smallest extents), an alternative smaller than ``min_alternative_share`` of
    the object's smallest silhouette at the blob's median depth, f² · face / z²
    pixels (a sliver beside a known object's outline), is none: the object's own
    blob may be another object's, so the size of the blob it takes is what counts.
    An object left without a blob is left out.
    """
    if not names:
        return {}
    free = above & ~_grow(explained, margin_px)
    free = cv2.morphologyEx(free.astype(np.uint8), cv2.MORPH_OPEN, np.ones((3, 3), np.uint8)).astype(bool)  # no one-pixel seams
    count, labels, stats, _ = cv2.connectedComponentsWithStats(free.astype(np.uint8), connectivity=8)
    blobs = sorted((i for i in range(1, count) if stats[i, cv2.CC_STAT_AREA] >= min_pixels), key=lambda i: -stats[i, cv2.CC_STAT_AREA])
    ordered = sorted(names, key=lambda n: -diameters.get(n, 0.0))
    out = {}

    def _big_enough(name: str, b: int) -> bool:
        if min_alternative_share <= 0 or depth is None or focal_px is None or not smallest_face_m2 or name not in smallest_face_m2:
            return True
        area = stats[b, cv2.CC_STAT_AREA]
        z = depth[(labels == b) & (depth > 0)]
        if not len(z):
            return False
        return area >= min_alternative_share * focal_px**2 * smallest_face_m2[name] / float(np.median(z)) ** 2

    for n, own in zip(ordered, blobs):
        others = [b for b in blobs if b != own and _big_enough(n, b)]
        out[n] = [labels == b for b in [own, *others][: max(1, alternatives)]]
    return out


def _grow(mask: np.ndarray, px: int) -> np.ndarray:
    if px <= 0 or not mask.any():
        return mask
    return cv2.dilate(mask.astype(np.uint8), np.ones((2 * px + 1, 2 * px + 1), np.uint8)).astype(bool)
