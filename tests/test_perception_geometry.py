"""Rotation grid round trips and Hough voting on exact vector fields."""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.perception.hough import centre_direction_field, hough_voting
from selfpose.perception.rotation_grid import RotationGrid, decompose, view_rotation
from selfpose.rotations import axis_angle, rot_z


@pytest.mark.parametrize("step", [10.0, 15.0, 30.0])
def test_rotation_grid_round_trips_index_to_rotation_to_index(step):
    grid = RotationGrid(step)
    idx = np.arange(grid.size)
    R = grid.rotations(idx)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)
    np.testing.assert_array_equal(grid.nearest(R), idx)


def test_rotation_grid_sizes():
    assert RotationGrid(5.0).shape == (36, 72, 72)
    assert RotationGrid(10.0).size == 18 * 36 * 36
    with pytest.raises(ValueError):
        RotationGrid(7.0)


def test_view_rotation_looks_at_the_object_with_z_up():
    R = view_rotation(np.radians(60.0), np.radians(30.0))
    d = np.array([np.sin(np.radians(60)) * np.cos(np.radians(30)), np.sin(np.radians(60)) * np.sin(np.radians(30)), np.cos(np.radians(60))])
    # The object centre lies straight ahead: camera-frame direction to it is +z.
    np.testing.assert_allclose(R @ (-d), [0, 0, 1], atol=1e-12)
    # The object's +z axis points up in the image (negative image y).
    assert (R @ [0, 0, 1])[1] < 0


def test_decompose_inverts_random_rotations():
    rng = np.random.default_rng(0)
    for _ in range(50):
        R = axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))
        el, az, ip = decompose(R)
        np.testing.assert_allclose(rot_z(ip) @ view_rotation(el, az), R, atol=1e-9)


def test_nearest_cell_is_within_half_a_step_in_angle():
    grid = RotationGrid(10.0)
    rng = np.random.default_rng(1)
    for _ in range(100):
        R = axis_angle(rng.normal(size=3), rng.uniform(0, np.pi))
        el, az, ip = decompose(R)
        if not (grid.step < el < np.pi - grid.step):
            continue  # near the poles a cell spans a small azimuth circle; checked by the round trip
        G = grid.rotations(grid.nearest(R))
        angle = np.degrees(np.arccos(np.clip((np.trace(G.T @ R) - 1) / 2, -1, 1)))
        assert angle <= 10.0 * np.sqrt(3) / 2 / np.sin(el) + 1e-6


def _synthetic_scene():
    h, w = 120, 160
    labels = np.zeros((h, w), np.int64)
    inst = np.zeros((h, w), np.int64)
    vv, uu = np.mgrid[0:h, 0:w]
    centres = {1: (40.3, 50.7), 2: (115.6, 70.2)}
    # Instance 1 (class 3): a disc whose centre is off the mask's own centroid, partly truncated.
    m1 = (uu - 35) ** 2 + (vv - 48) ** 2 < 22**2
    m2 = (np.abs(uu - 112) < 25) & (np.abs(vv - 72) < 18)
    labels[m1], inst[m1] = 3, 1
    labels[m2], inst[m2] = 5, 2
    return labels, inst, centres


def test_hough_voting_recovers_exact_centres():
    labels, inst, centres = _synthetic_scene()
    field = centre_direction_field(inst, centres)
    depth = np.where(inst == 1, 0.7, 0.9)
    dets = {d.label: d for d in hough_voting(labels, field, depth)}
    assert set(dets) == {3, 5}
    np.testing.assert_allclose(dets[3].center, centres[1], atol=1e-6)
    np.testing.assert_allclose(dets[5].center, centres[2], atol=1e-6)
    assert dets[3].depth == pytest.approx(0.7)
    assert dets[3].mask.sum() == (inst == 1).sum()
    assert dets[5].box == (88, 55, 136, 89)


def test_hough_voting_separates_two_instances_of_one_class_and_ignores_noise():
    labels, inst, centres = _synthetic_scene()
    labels[labels > 0] = 2
    field = centre_direction_field(inst, centres)
    rng = np.random.default_rng(0)
    noisy = field + rng.normal(scale=0.05, size=field.shape) * (inst > 0)[..., None]
    dets = hough_voting(labels, noisy, max_instances=3, stride=2)
    assert len(dets) == 2
    found = sorted(d.center for d in dets)
    np.testing.assert_allclose(found, sorted(centres.values()), atol=0.5)


def test_a_seed_where_the_rays_meet_is_the_peak_without_the_accumulator(monkeypatch):
    import selfpose.perception.hough as hough

    labels, inst, centres = _synthetic_scene()
    rng = np.random.default_rng(2)
    field = centre_direction_field(inst, centres) + rng.normal(scale=0.03, size=(*inst.shape, 2)) * (inst > 0)[..., None]
    voted = {d.label: d for d in hough_voting(labels, field)}
    accumulate = hough._accumulate
    calls = []
    monkeypatch.setattr(hough, "_accumulate", lambda *a: calls.append(1) or accumulate(*a))
    near = (centres[1][0] + 1.5, centres[1][1] - 1.0)  # a tracked pose's projected origin, 2 px off
    seeded = {d.label: d for d in hough_voting(labels, field, seeds={3: near})}
    assert len(calls) == 1  # class 5 alone was voted for
    np.testing.assert_allclose(seeded[3].center, voted[3].center, atol=0.05)
    assert (seeded[3].mask != voted[3].mask).sum() <= 0.01 * voted[3].mask.sum()
    assert seeded[5].center == voted[5].center and np.array_equal(seeded[5].mask, voted[5].mask)
    # a seed the class's pixels do not point at (the object moved) is no peak: the class is voted for as without it
    calls.clear()
    far = {d.label: d for d in hough_voting(labels, field, seeds={3: (centres[1][0] + 25.0, centres[1][1])})}
    assert len(calls) == 2
    assert far[3].center == voted[3].center and np.array_equal(far[3].mask, voted[3].mask)


def test_stray_pixels_do_not_stretch_a_detection():
    labels, inst, centres = _synthetic_scene()
    field = centre_direction_field(inst, centres)
    # A few far-away pixels of class 3 that happen to point at its centre.
    for v, u in ((110, 150), (111, 150), (110, 151)):
        labels[v, u] = 3
        d = np.array([centres[1][0] - u, centres[1][1] - v])
        field[v, u] = d / np.linalg.norm(d)
    det = {d.label: d for d in hough_voting(labels, field)}[3]
    np.testing.assert_allclose(det.center, centres[1], atol=1e-6)
    assert det.box[2] < 60 and det.box[3] < 75  # the box stays on the disc
    assert not det.mask[110, 150]


def test_masked_roi_is_the_roi_with_black_outside_the_mask():
    from selfpose.geometry import intrinsics
    from selfpose.perception.roi import crop_masked_roi, crop_roi

    rng = np.random.default_rng(0)
    image = rng.integers(1, 255, (120, 160, 3), dtype=np.uint8)
    mask = np.zeros((120, 160), bool)
    mask[40:80, 60:100] = True
    K = intrinsics(150.0, 150.0, 79.5, 59.5)
    roi = crop_masked_roi(image, mask, K, 80.0, 60.0, 0.5, 0.2, 32)
    plain = crop_roi(image, K, 80.0, 60.0, 0.5, 0.2, 32)
    kept = roi.max(-1) > 0
    assert 0.1 < kept.mean() < 0.9
    np.testing.assert_array_equal(roi[kept], plain[kept])
    with pytest.raises(ValueError, match="mask shape"):
        crop_masked_roi(image, mask[:-1], K, 80.0, 60.0, 0.5, 0.2, 32)


def test_ray_intersection_is_exact_and_weights_silence_a_bad_ray():
    from selfpose.perception.hough import intersect_rays

    centre = np.array([30.0, 20.0])
    rng = np.random.default_rng(1)
    pts = rng.uniform(0, 60, (12, 2))
    dirs = (centre - pts) / np.linalg.norm(centre - pts, axis=1, keepdims=True)
    np.testing.assert_allclose(intersect_rays(pts, dirs), centre, atol=1e-9)
    bad = np.vstack([dirs[:-1], [[1.0, 0.0]]])  # the last ray points elsewhere
    assert np.linalg.norm(intersect_rays(pts, bad) - centre) > 0.1
    weights = np.r_[np.ones(11), 0.0]
    np.testing.assert_allclose(intersect_rays(pts, bad, weights), centre, atol=1e-9)


def test_hough_voting_finds_a_centre_outside_the_image():
    # An object cut by the bottom border: its centre lies 10 px below the image.
    h, w = 60, 80
    vv, uu = np.mgrid[0:h, 0:w]
    centre = (40.3, 69.6)
    inst = ((uu - centre[0]) ** 2 + (vv - centre[1]) ** 2 < 22**2).astype(np.int64)
    labels = inst * 2
    dets = hough_voting(labels, centre_direction_field(inst, {1: centre}))
    assert len(dets) == 1
    np.testing.assert_allclose(dets[0].center, centre, atol=1e-6)
    # Without the margin the accumulator ends at the border, and so does the centre.
    inside = hough_voting(labels, centre_direction_field(inst, {1: centre}), margin=0.0)
    assert all(abs(d.center[1] - centre[1]) > 5 for d in inside)


def test_full_resolution_labels_put_smooth_boundaries_where_the_probabilities_cross():
    from selfpose.perception.detector import full_resolution_labels

    # Class 1 on the left half of a 4×4 map: at 4× the boundary falls exactly between columns 7 and 8.
    probs = np.zeros((4, 4, 2), np.float32)
    probs[:, :2, 1] = probs[:, 2:, 0] = 1.0
    labels = full_resolution_labels(probs, (16, 16))
    assert labels.shape == (16, 16)
    assert (labels[:, :8] == 1).all() and (labels[:, 8:] == 0).all()
    # A diagonal boundary moves by about one full-resolution pixel per row, not in 4-pixel steps.
    v, u = np.mgrid[0:8, 0:8]
    p1 = 1 / (1 + np.exp(-(u - v - 0.5) * 2.0))
    diagonal = np.stack([1 - p1, p1], -1).astype(np.float32)
    labels = full_resolution_labels(diagonal, (32, 32))
    first = [int(np.argmax(row == 1)) for row in labels[4:28]]
    steps = np.diff(first)
    assert (steps >= 0).all() and steps.max() <= 2 and len(set(first)) >= 15  # nearest-neighbour: 6


@pytest.mark.parametrize("step", [1.0, 0.5])
def test_the_ray_accumulator_counts_each_ray_once_per_cell(step):
    """Against a count by sets: every ray adds 1 to each cell it samples, however many of its samples fall there.

    Some rays start outside the grid (v up to 30 on a grid 24 high) and some leave it early: sampled only as far as
    they can reach a cell, they count as sampled to the end.
    """
    from selfpose.perception.hough import _accumulate

    rng = np.random.default_rng(3)
    pts = rng.uniform(0, 30, (60, 2))
    angle = rng.uniform(0, 2 * np.pi, 60)
    dirs = np.column_stack([np.cos(angle), np.sin(angle)])
    h, w, max_len = 24, 32, 40.0
    expected = np.zeros((h, w))
    for p, d in zip(pts, dirs):
        cells = set()
        for t in np.arange(step, max_len, step):
            u, v = np.rint(p + d * t).astype(int)
            if 0 <= u < w and 0 <= v < h:
                cells.add((v, u))
        for v, u in cells:
            expected[v, u] += 1
    np.testing.assert_array_equal(_accumulate(pts, dirs, (h, w), max_len, step), expected)


def test_mask_box_holds_every_true_pixel_and_is_empty_for_an_empty_mask():
    from selfpose.geometry import mask_box

    mask = np.zeros((48, 64), bool)
    mask[5, 7] = mask[20, 30] = mask[11, 60] = True
    rows, cols = mask_box(mask)
    assert (rows.start, rows.stop, cols.start, cols.stop) == (5, 21, 7, 61)
    assert mask[rows, cols].sum() == mask.sum() and np.array_equal(np.argwhere(mask[rows, cols]) + [5, 7], np.argwhere(mask))
    assert mask[mask_box(np.zeros((4, 4), bool))].size == 0


def test_full_resolution_labels_are_the_argmax_of_the_upsampled_probabilities_ties_to_the_first_class():
    import cv2

    from selfpose.perception.detector import full_resolution_labels

    rng = np.random.default_rng(3)
    for classes in (1, 3, 6):
        probs = rng.random((30, 40, classes)).astype(np.float32)
        probs[5:9, 5:9] = 0.5  # every class equal: the first wins
        up = cv2.resize(probs, (160, 120), interpolation=cv2.INTER_LINEAR).reshape(120, 160, classes)
        labels = full_resolution_labels(probs, (160, 120))
        assert labels.dtype == np.int64 and np.array_equal(labels, up.argmax(-1))
        assert (labels[25:30, 25:30] == 0).all()
