"""The simulated Panda: kinematics against PyBullet, calibration drift, motion, IK errors and a real grasp."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from selfpose.geometry import invert, look_at, make_transform
from selfpose.interfaces import READY_JOINTS, Robot
from selfpose.objects.catalog import Catalog
from selfpose.rotations import rotation_angle
from selfpose.world import RobotImperfections, WorldConfig, make_world, noiseless
from selfpose.world.errors import UnreachablePose, WorldError
from selfpose.world.robot import PandaKinematics, pose_error
from selfpose.world.scene import GRASP_LINK, HAND_LINK


@pytest.fixture(scope="module")
def perfect(cache):
    world = make_world(noiseless(WorldConfig()).with_resolution(160, 120), Catalog(cache), cache_dir=cache)
    yield world
    world.close()


@pytest.fixture(scope="module")
def biased(cache):
    imp = RobotImperfections(encoder_noise_rad=0.0, joint_offset_rad=0.0, hand_eye_translation_m=0.007,
                             hand_eye_rotation_rad=0.012)
    config = dataclasses.replace(WorldConfig(seed=5), imperfections=imp).with_resolution(160, 120)
    world = make_world(config, Catalog(cache), cache_dir=cache)
    yield world
    world.close()


def test_the_robot_implements_the_interface_and_starts_ready(perfect):
    assert isinstance(perfect.robot, Robot)
    assert np.allclose(perfect.robot.joint_positions(), READY_JOINTS, atol=1e-3)
    lo, hi = perfect.robot.joint_limits
    assert lo.shape == hi.shape == (7,) and np.all(lo < hi)


def test_forward_kinematics_matches_pybullet_link_poses_without_noise(perfect):
    robot, scene = perfect.robot, perfect._scene
    rng = np.random.default_rng(0)
    for k in range(3):
        q = np.asarray(READY_JOINTS) + (rng.uniform(-0.4, 0.4, 7) if k else 0.0)
        robot.move_to_joints(q)
        q_meas = robot.joint_positions()
        for frame, link in (("hand", HAND_LINK), ("grasp", GRASP_LINK)):
            T_fk = robot.forward_kinematics(q_meas, frame)
            assert np.abs(T_fk - scene.link_pose(link)).max() < 1e-6, frame
        # the camera: FK equals the oracle's true camera pose when calibration is perfect
        assert np.abs(robot.forward_kinematics(frame="camera") - perfect.oracle.T_base_cam()).max() < 1e-6


def test_numpy_jacobian_matches_finite_differences():
    kin = PandaKinematics()
    q = np.asarray(READY_JOINTS) + 0.1
    T, J = kin.forward_with_jacobian(q, "grasp")
    eps = 1e-6
    for k in range(7):
        dq = np.zeros(7)
        dq[k] = eps
        T2 = kin.forward(q + dq, "grasp")
        assert np.allclose((T2[:3, 3] - T[:3, 3]) / eps, J[:3, k], atol=1e-5)
        dR = T2[:3, :3] @ T[:3, :3].T
        w = np.array([dR[2, 1] - dR[1, 2], dR[0, 2] - dR[2, 0], dR[1, 0] - dR[0, 1]]) / (2 * eps)
        assert np.allclose(w, J[3:, k], atol=1e-5)


def test_hand_eye_bias_makes_the_camera_pose_drift_by_the_configured_amount(biased):
    T_fk = biased.robot.forward_kinematics(frame="camera")
    T_true = biased.oracle.T_base_cam()
    # the error sits in the camera frame: T_true⁻¹ · T_fk is exactly the configured bias
    err = invert(T_true) @ T_fk
    assert np.linalg.norm(err[:3, 3]) == pytest.approx(0.007, abs=1e-6)
    assert rotation_angle(np.eye(3), err[:3, :3]) == pytest.approx(0.012, abs=1e-6)
    # the hand itself is exact: joints carry no noise in this world
    assert np.abs(biased.robot.forward_kinematics(frame="hand") - biased._scene.link_pose(HAND_LINK)).max() < 1e-6


def test_encoder_noise_has_the_configured_spread(cache):
    imp = RobotImperfections(encoder_noise_rad=3e-4, joint_offset_rad=0.0, hand_eye_translation_m=0.0,
                             hand_eye_rotation_rad=0.0)
    config = dataclasses.replace(noiseless(WorldConfig()), imperfections=imp).with_resolution(160, 120)
    with make_world(config, Catalog(cache), cache_dir=cache) as world:
        reads = np.array([world.robot.joint_positions() for _ in range(400)])
        truth = world.oracle.joint_positions()
    assert np.allclose(reads.mean(0), truth, atol=1e-4)
    assert reads.std(0) == pytest.approx(np.full(7, 3e-4), rel=0.2)


def test_look_at_moves_the_camera_there(perfect):
    target = np.array([0.5, 0.0, 0.05])
    eye = np.array([0.25, 0.05, 0.45])
    result = perfect.robot.move_camera_look_at(eye, target)
    assert result.reached
    t_err, r_err = pose_error(perfect.oracle.T_base_cam(), look_at(eye, target))
    assert t_err < 2e-3 and r_err < 0.01  # position control settles within a millimetre or two


def test_unreachable_look_at_is_a_clear_error_and_the_arm_stays(perfect):
    robot = perfect.robot
    before = robot.joint_positions()
    with pytest.raises(UnreachablePose, match="no joint configuration"):
        robot.move_camera_look_at([1.8, 0.0, 0.6], [2.2, 0.0, 0.0])
    assert np.allclose(robot.joint_positions(), before, atol=1e-6)
    with pytest.raises(WorldError, match="outside its limits"):
        robot.move_to_joints([0, 0, 0, 0.5, 0, 1.0, 0])  # joint 4 must be negative
    with pytest.raises(WorldError):
        robot.move_camera_look_at([0.5, 0, 0.5], [0.5, 0, 0.5])  # eye = target
    assert np.allclose(robot.joint_positions(), before, atol=1e-6)
    # still usable
    assert robot.move_to_joints(READY_JOINTS).reached
    assert perfect.camera.capture().depth.shape == (120, 160)


def test_trajectory_execution_follows_the_way_points(perfect):
    robot = perfect.robot
    q0 = np.asarray(READY_JOINTS)
    robot.move_to_joints(q0)
    traj = q0 + np.linspace(0, 1, 6)[:, None] * np.array([0.3, 0.1, 0, -0.1, 0, 0.2, 0.3])
    result = robot.execute_trajectory(traj, dt=0.2)
    assert result.reached and result.duration >= 5 * 0.2
    assert np.allclose(robot.joint_positions(), traj[-1], atol=3e-3)
    with pytest.raises(WorldError):
        robot.execute_trajectory(traj[:, :6], dt=0.2)
    with pytest.raises(WorldError, match="above its limit"):
        robot.execute_trajectory(traj[::-1], dt=0.01)  # 0.3 rad in 10 ms


def test_gripper_closes_on_a_catalog_box_and_lifts_it_ten_centimetres(cache):
    with make_world(WorldConfig(seed=1).with_resolution(160, 120), Catalog(cache), cache_dir=cache) as world:
        robot = world.robot
        box = world.workspace._catalog.get("sugar_box")  # 38 × 89 × 175 mm, 0.51 kg
        spot = np.array([0.5, 0.05])
        # stand it with its thin side across the fingers (the hand's y axis is base -y when pointing down)
        T_obj = make_transform(np.array([[0, -1, 0], [1, 0, 0], [0, 0, 1.0]]), [*spot, box.extents[2] / 2 + 0.002])
        down = np.diag([1.0, -1.0, -1.0])
        top = box.extents[2]
        grasp = make_transform(down, [*spot, top - 0.035])
        robot.gripper_open()
        assert robot.gripper_width() == pytest.approx(0.08, abs=1e-3)
        robot.move_to_joints(robot.inverse_kinematics(make_transform(down, [*spot, top + 0.1]), "grasp"))
        iid = world.workspace.place("sugar_box", T_obj)
        assert robot.move_to_joints(robot.inverse_kinematics(grasp, "grasp"), speed=0.3).reached
        width = robot.gripper_close()
        assert width == pytest.approx(box.extents[0], abs=0.004)  # closed on the box, not on air
        z0 = world.oracle.T_base_obj(iid)[2, 3]
        lift = grasp.copy()
        lift[2, 3] += 0.10
        robot.move_to_joints(robot.inverse_kinematics(lift, "grasp"), speed=0.3)
        world._scene.step(240)  # hold it for a second
        assert world.oracle.T_base_obj(iid)[2, 3] - z0 == pytest.approx(0.10, abs=0.01)
        assert robot.gripper_width() == pytest.approx(width, abs=0.002)
