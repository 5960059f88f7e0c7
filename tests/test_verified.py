"""The latest verified base-frame poses of a static scene, carried into new cameras; the table that supports them."""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.initialization import ObjectPose
from selfpose.estimation.verified import VerifiedPoses
from selfpose.geometry import invert, make_transform
from selfpose.rotations import rot_z


def test_accepted_poses_are_kept_in_the_base_frame_and_come_back_in_another_camera():
    T_base_obj = make_transform(rot_z(0.3), [0.5, 0.1, 0.05])
    cam0, cam1 = make_transform(rot_z(1.0), [0.1, 0.0, 0.6]), make_transform(rot_z(-0.4), [0.3, -0.2, 0.5])
    known = VerifiedPoses()
    failed = known.remember([ObjectPose("box", invert(cam0) @ T_base_obj, Verdict(True, 0.9, 0.001, 100)),
                             ObjectPose("can", np.eye(4), Verdict.failed("similarity 0.2 < 0.5"))], cam0)
    assert failed == ["can"] and list(known.poses) == ["box"]
    assert np.allclose(known.get("box"), T_base_obj)
    assert np.allclose(known.in_camera(cam1)["box"], invert(cam1) @ T_base_obj)
    known.keep_only(["can"])
    assert known.in_camera(cam1) == {}


def test_a_pose_sunk_into_the_table_is_measured_below_its_plane_and_what_stands_on_it_is_above():
    from selfpose.estimation.evaluation import support_depth, table_plane
    from selfpose.estimation.initialization import above_plane
    from selfpose.geometry import intrinsics, look_at

    # a camera 0.6 m above a table at z = 0.1, looking down; a 4 cm cube's points
    T_base_cam = look_at(np.array([0.0, 0.0, 0.7]), np.array([0.0, 0.0, 0.1]), np.array([1.0, 0.0, 0.0]))
    plane = table_plane(T_base_cam, 0.1)
    cube = np.array([[x, y, z] for x in (-0.02, 0.02) for y in (-0.02, 0.02) for z in (-0.02, 0.02)])
    on_table = invert(T_base_cam) @ make_transform(rot_z(0.3), [0.05, 0.0, 0.12])  # resting on the table
    sunk = invert(T_base_cam) @ make_transform(np.eye(3), [0.05, 0.0, 0.095])  # its top 1.5 cm above, most of it inside
    assert support_depth(cube, on_table, plane) == 0.0
    assert support_depth(cube, sunk, plane) == pytest.approx(0.025)
    # what stands on the table: a depth image of the table (0.6 m) with a 5 cm tall block in its middle
    K = intrinsics(100.0, 100.0, 31.5, 23.5)
    depth = np.full((48, 64), 0.6, np.float32)
    depth[20:28, 28:36] = 0.55
    depth[0, 0] = 0.0  # a hole
    above = above_plane(depth, K, plane)
    assert above[20:28, 28:36].all() and above.sum() == 64
