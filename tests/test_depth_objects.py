"""Objects without a segmentation class found from depth: the table's plane fitted, the unexplained blobs given out."""

from __future__ import annotations

import numpy as np

from selfpose.estimation.depth_objects import above_plane, fit_plane, unexplained_masks
from selfpose.geometry import backproject, intrinsics

K = intrinsics(300.0, 300.0, 159.5, 119.5)
H, W = 240, 320


def _table_depth(normal, d, noise=0.0005, seed=0):
    """Depth (H, W) of the plane n·p + d = 0 seen from the origin, with a box-shaped bump standing on it and noise."""
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    rays = backproject(np.ones((H, W), np.float32), K)  # points at z = 1 along each pixel's ray
    z = -d / (rays @ n)
    z = np.where(z > 0, z, 0.0)
    z = z + np.random.default_rng(seed).normal(0, noise, z.shape)
    z[100:140, 60:110] -= 0.05  # something 5 cm nearer than the table there
    return z.astype(np.float32), np.append(n, d)


def test_fit_plane_finds_the_table_under_what_stands_on_it():
    depth, truth = _table_depth([0.0, -0.6, -0.8], 0.5)
    plane = fit_plane(depth, K)
    assert plane is not None
    assert abs(float(plane[:3] @ truth[:3])) > 0.999 and abs(abs(plane[3]) - truth[3]) < 0.003
    assert plane[3] > 0  # oriented towards the camera: what stands on it is "above"
    above = above_plane(depth, K, plane)
    assert above[105:135, 65:105].all() and above.sum() < 40 * 50 * 1.2
    depth[:] = 0
    assert fit_plane(depth, K) is None


def test_unexplained_blobs_go_to_the_largest_objects_and_explained_pixels_are_left_out():
    above = np.zeros((H, W), bool)
    above[20:80, 20:80] = True  # 3,600 px: explained by a segmented object
    above[100:160, 100:150] = True  # 3,000 px
    above[30:50, 200:230] = True  # 600 px
    above[200:205, 10:15] = True  # 25 px: noise
    explained = np.zeros((H, W), bool)
    explained[22:78, 22:78] = True  # the segmentation's mask, slightly smaller than the object
    masks = unexplained_masks(["small", "big", "third"], above, explained, {"small": 0.08, "big": 0.2, "third": 0.05}, min_pixels=40)
    assert set(masks) == {"big", "small"}  # two blobs left: the explained one and the noise are not given out
    assert masks["big"][130, 120] and masks["big"].sum() > 2800
    assert masks["small"][40, 210] and not masks["small"][130, 120]
    assert unexplained_masks([], above, explained, {}) == {}
