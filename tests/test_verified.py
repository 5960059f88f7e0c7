"""The latest verified base-frame poses of a static scene, carried into new cameras."""

from __future__ import annotations

import numpy as np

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
