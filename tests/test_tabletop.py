"""What depth alone finds on the table, and the gate's depth vouch for objects colour cannot judge."""

from __future__ import annotations

import numpy as np

from selfpose.collect.tabletop import TabletopSettings, above_table, tabletop_centre
from selfpose.estimation.evaluation import GateSettings, Verdict, depth_vouch
from selfpose.geometry import intrinsics, look_at

HALF = (0.17, 0.24)  # the workspace area's half sizes (the simulated cell's)


def _table_with_box(K, T_base_cam, size=(160, 120)):
    """A depth image of the plane z = 0 with a 6 cm box standing at (0.5, 0, 0): ray casting, metres."""
    w, h = size
    us, vs = np.meshgrid(np.arange(w), np.arange(h))
    rays = np.stack([(us - K[0, 2]) / K[0, 0], (vs - K[1, 2]) / K[1, 1], np.ones_like(us, dtype=float)], -1)
    R, o = T_base_cam[:3, :3], T_base_cam[:3, 3]
    d = rays @ R.T  # base-frame directions per unit camera z
    t_table = -o[2] / d[..., 2]
    t_box = (0.06 - o[2]) / d[..., 2]
    hit = o + t_box[..., None] * d
    on_top = (np.abs(hit[..., 0] - 0.5) < 0.03) & (np.abs(hit[..., 1]) < 0.03)
    depth = np.where(on_top, t_box, t_table)
    return depth.astype(np.float32), on_top


def test_above_table_finds_the_box_and_not_the_table():
    K = intrinsics(150.0, 150.0, 79.5, 59.5)
    T = look_at(np.array([0.5 - 0.29, 0.0, 0.41]), np.array([0.5, 0.0, 0.05]), np.array([0.0, 0.0, 1.0]))
    depth, top = _table_with_box(K, T)
    mask = above_table(depth, K, T, [0.5, 0.0, 0.0], HALF)
    assert top.sum() > 50 and (mask == top).all()
    # holes and far-away things are not on the table; a box outside the area neither
    assert not above_table(depth, K, T, [2.0, 0.0, 0.0], HALF).any()
    assert not above_table(np.zeros_like(depth), K, T, [0.5, 0.0, 0.0], HALF).any()
    assert not above_table(depth, K, T, [0.5, 0.0, 0.0], HALF, TabletopSettings(min_pixels=10_000)).any()


def test_depth_vouches_only_for_a_matching_silhouette_and_depth():
    known = np.zeros((40, 40), bool)
    known[10:30, 10:30] = True
    colour_failed = Verdict(False, 0.1, 0.004, 300, "similarity 0.10 < 0.5")
    g = GateSettings()
    assert depth_vouch(colour_failed, known.copy(), known, g).accepted
    shifted = np.roll(known, 8, axis=1)  # IoU 12/28 ≈ 0.43
    v = depth_vouch(colour_failed, shifted, known, g)
    assert not v.accepted and "IoU" in v.reason
    assert not depth_vouch(Verdict(False, 0.1, 0.02, 300, "similarity 0.10 < 0.5"), known, known, g).accepted  # depth says no
    assert not depth_vouch(Verdict(False, 0.9, 0.02, 300, "depth error 20 mm > 10 mm"), known, known, g).accepted  # another failure
    # colour passing does not excuse a silhouette that does not match
    passed = Verdict(True, 0.55, 0.004, 300)
    assert depth_vouch(passed, known.copy(), known, g) is passed
    assert not depth_vouch(passed, shifted, known, g).accepted


def test_the_middle_of_what_stands_on_the_table():
    K = intrinsics(150.0, 150.0, 79.5, 59.5)
    T = look_at(np.array([0.5 - 0.29, 0.0, 0.41]), np.array([0.5, 0.0, 0.05]), np.array([0.0, 0.0, 1.0]))
    depth, _ = _table_with_box(K, T)
    middle = tabletop_centre(depth, K, T, [0.45, 0.05, 0.0], HALF)
    assert middle is not None and np.allclose(middle[:2], [0.5, 0.0], atol=0.02) and middle[2] == 0.0  # the box's top is what is seen
    assert tabletop_centre(np.zeros_like(depth), K, T, [0.5, 0.0, 0.0], HALF) is None
