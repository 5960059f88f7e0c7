"""Interaction in the simulated cell: planning around estimated obstacles, grasp-and-place, push, scene change.

The "estimates" here are the oracle's true poses (or made-up obstacles that are
not in the world at all): the interaction code sees only them and the Robot
interface, and the oracle then says what happened in the world.
"""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.geometry import make_transform
from selfpose.interaction.grasp_place import GraspPlaceSettings, choose_grasp, grasp_and_place, grasp_order
from selfpose.interaction.grasps import Grasp, object_grasps
from selfpose.interaction.planning import CollisionScene, EstimatedObject, MotionPlanner, PlannerSettings, densify, time_parametrize
from selfpose.interaction.push import ChangeSettings, PushSettings, push, scene_changed, workspace_mask
from selfpose.interfaces import READY_JOINTS
from selfpose.objects.catalog import Catalog
from selfpose.rotations import rot_z, rotation_angle
from selfpose.world import WorldConfig, make_world, noiseless

DOWN = np.diag([1.0, -1.0, -1.0])  # grasp frame pointing straight down, as at the ready pose


def _world(cache, seed: int = 0):
    return make_world(noiseless(WorldConfig(seed=seed)).with_resolution(160, 120), Catalog(cache), cache_dir=cache)


def _estimates(world) -> list[EstimatedObject]:
    return [EstimatedObject(o.name, o.model, world.oracle.T_base_obj(o.instance_id)) for o in world.oracle.objects()]


def _planner(world, **settings) -> MotionPlanner:
    scene = CollisionScene(T_hand_cam=world.robot.T_hand_cam)
    return MotionPlanner(scene, world.robot.joint_limits, PlannerSettings(**settings))


def _top_down_grasp(model) -> Grasp:
    """Across the brick's x side, 2 cm below its top, the fingers closing along the object's x."""
    R = np.stack([[0.0, 1.0, 0.0], [1.0, 0.0, 0.0], [0.0, 0.0, -1.0]], axis=1)
    return Grasp(make_transform(R, [0.0, 0.0, model.extents[2] / 2 - 0.02]), float(model.extents[0]), 1.0)


# -- pure functions ---------------------------------------------------------------------------

def test_time_parametrization_keeps_joint_speed_and_ends_on_the_path():
    path = np.array([np.zeros(7), np.full(7, 0.5), np.r_[np.full(6, 0.5), -0.7]])
    dt, v = 0.05, 0.6
    out = time_parametrize(path, dt, v, 1.5)
    steps = np.abs(np.diff(np.vstack([path[:1], out]), axis=0)).max(axis=1)
    assert steps.max() <= v * dt + 1e-9
    assert np.allclose(out[-1], path[-1])
    # the profile accelerates and decelerates: slow at both ends, at speed in the middle
    assert steps[0] < 0.25 * v * dt and steps[-1] < 0.25 * v * dt and steps.max() > 0.95 * v * dt
    # total time is about length / speed plus the ramps
    assert len(out) * dt == pytest.approx(1.7 / v + v / 1.5, abs=2 * dt)
    assert np.abs(np.diff(densify(path, 0.02), axis=0)).max() <= 0.02 + 1e-12


def test_grasp_order_prefers_top_down_grasps_and_drops_those_from_below():
    side = make_transform(np.stack([[0, 0, 1.0], [0, 1.0, 0], [-1.0, 0, 0]], axis=1), np.zeros(3))  # approach along +x
    from_below = np.eye(4)  # approach along +z: up, out of the table
    T = np.stack([side, make_transform(DOWN, np.zeros(3)), from_below])
    order = grasp_order(T, np.array([1.0, 0.6, 1.0]), GraspPlaceSettings(vertical_weight=0.5, min_verticality=0.0))
    assert order.tolist() == [1, 0]


def test_scene_changed_sees_a_moved_object_not_noise():
    rng = np.random.default_rng(0)
    before = np.full((60, 80), 0.5, dtype=np.float32)
    before[20:30, 20:30] = 0.45  # an object 5 cm high
    noisy = before + rng.normal(0, 0.002, before.shape).astype(np.float32)
    noisy[rng.random(before.shape) < 0.05] = 0.0  # holes are not changes
    after = noisy.copy()
    after[20:30, 20:30] = 0.5
    after[20:30, 40:50] = 0.45
    assert not scene_changed(before, noisy)
    assert scene_changed(before, after)
    mask = np.zeros(before.shape, dtype=bool)
    mask[:, 60:] = True  # the change lies outside
    assert not scene_changed(before, after, mask)
    assert not scene_changed(before, np.zeros_like(before), settings=ChangeSettings())  # no valid pixels: no evidence


# -- the planner ----------------------------------------------------------------------------

def test_planner_goes_around_an_estimated_obstacle_and_every_state_is_free(cache):
    with _world(cache) as world:
        robot = world.robot
        planner = _planner(world)
        box = world.workspace._catalog.get("cracker_box")  # 16 x 6 x 21 cm, standing between start and goal
        T_box = make_transform(rot_z(np.pi / 2), [0.45, 0.0, box.extents[2] / 2])
        planner.scene.set_objects([EstimatedObject("cracker_box", box, T_box)])
        q_a = robot.inverse_kinematics(make_transform(DOWN, [0.45, 0.22, 0.08]), "grasp")
        q_b = robot.inverse_kinematics(make_transform(DOWN, [0.45, -0.22, 0.08]), "grasp")
        assert planner.scene.is_free(q_a) and planner.scene.is_free(q_b)
        direct = densify(np.stack([q_a, q_b]), planner.settings.check_step_rad)
        assert not planner.scene.path_is_free(direct)
        result = planner.plan(q_a, q_b)
        assert result.ok and result.planner == "rrtconnect", result.reason
        assert result.time_s < 10
        assert np.allclose(result.path[-1], q_b, atol=1e-6)
        assert np.abs(result.path[0] - q_a).max() <= planner.settings.joint_speed_rad_s * result.dt + 1e-9
        assert planner.scene.path_is_free(densify(np.vstack([q_a, result.path]), planner.settings.check_step_rad))
        assert result.length_rad <= result.raw_length_rad + 1e-9
        # the robot can follow it: no joint faster than its limit, and it arrives
        robot.move_to_joints(q_a)  # (the box is only an estimate: the straight way there is clear)
        motion = robot.execute_trajectory(result.path, result.dt)
        assert motion.reached
        # a goal inside the obstacle is refused at once
        q_in = robot.inverse_kinematics(make_transform(DOWN, [0.45, 0.0, 0.12]), "grasp")
        assert planner.plan(q_b, q_in).reason == "goal in collision"
        planner.scene.close()


def test_rrtstar_plans_too(cache):
    with _world(cache) as world:
        # a short free-space problem: the test is that RRT* runs and returns a checked path, not its speed
        # (its budget is wall time: 0.5 s found none in 3 attempts once on a slowed shared VM, so it gets 2 s)
        planner = _planner(world, algorithm="rrtstar", rrtstar_time_s=2.0, try_direct=False, attempts=3)
        q_a = np.asarray(READY_JOINTS)
        q_b = world.robot.inverse_kinematics(make_transform(DOWN, [0.45, 0.1, 0.35]), "grasp")
        result = planner.plan(q_a, q_b)
        assert result.ok and result.planner == "rrtstar"
        assert result.time_s >= 2.0  # RRT* spends its budget
        assert planner.scene.path_is_free(result.path)
        planner.scene.close()


# -- grasp and place ---------------------------------------------------------------------------

def test_grasp_and_place_moves_an_isolated_brick_to_a_free_spot(cache):
    with _world(cache) as world:
        robot = world.robot
        world.workspace.present(names=["foam_brick"], seed=3)
        (target,) = _estimates(world)
        (iid,) = [o.instance_id for o in world.oracle.objects()]
        grasps = object_grasps(target.model, count=100, cache_dir=cache)
        planner = _planner(world)
        q0 = robot.joint_positions()
        result = grasp_and_place(robot, world.workspace, planner, target, grasps, [], np.random.default_rng(0))
        assert result.success and result.reason == "ok", (result.reason, result.rejected)
        assert result.width_m == pytest.approx(np.sort(target.model.extents)[0], abs=0.01)  # closed on the brick
        assert result.rotated_rad != 0
        T_now = world.oracle.T_base_obj(iid)
        # it lies where the planner meant to put it, on the table, upright as before
        assert np.linalg.norm(T_now[:2, 3] - result.place_pose[:2, 3]) < 0.03
        assert np.linalg.norm(T_now[:2, 3] - target.T_base_obj[:2, 3]) > 0.05
        assert T_now[2, 3] == pytest.approx(target.T_base_obj[2, 3], abs=0.01)
        # still resting the same way: "up" in the object frame is the same direction (the yaw changed)
        up_now, up_before = T_now[2, :3], target.T_base_obj[2, :3]
        assert np.degrees(np.arccos(np.clip(up_now @ up_before, -1.0, 1.0))) < 10
        # turned about the vertical as planned (the brick's x axis follows the place pose's)
        assert np.degrees(rotation_angle(T_now[:3, :3], result.place_pose[:3, :3])) < 15
        half = world.workspace.half_extent
        assert np.all(np.abs(T_now[:2, 3] - world.workspace.centre[:2]) <= np.asarray(half) + 0.03)
        assert robot.gripper_width() > 0.07  # let go
        assert result.returned and np.abs(robot.joint_positions() - q0).max() < 0.01  # back at the view pose
        planner.scene.close()


def test_a_grasp_on_a_wrong_estimate_closes_on_nothing_and_says_slipped(cache):
    with _world(cache) as world:
        robot = world.robot
        world.workspace.present(names=["foam_brick"], seed=1)
        (target,) = _estimates(world)
        (iid,) = [o.instance_id for o in world.oracle.objects()]
        # the estimate is 15 cm off, on empty table
        T_wrong = target.T_base_obj.copy()
        T_wrong[0, 3] += 0.15 if T_wrong[0, 3] < 0.5 else -0.15
        wrong = EstimatedObject(target.name, target.model, T_wrong)
        planner = _planner(world)
        q0 = robot.joint_positions()
        result = grasp_and_place(robot, world.workspace, planner, wrong, [_top_down_grasp(target.model)], [], np.random.default_rng(0))
        assert (result.success, result.reason) == (False, "slipped")
        assert result.width_m < 0.003 and result.place_pose is None
        assert np.allclose(world.oracle.T_base_obj(iid), target.T_base_obj, atol=2e-3)  # the real brick was not touched
        assert result.returned and np.abs(robot.joint_positions() - q0).max() < 0.01
        planner.scene.close()


def test_grasp_and_place_in_clutter_leaves_the_others_where_they_were(cache):
    with _world(cache, seed=1) as world:
        world.workspace.present(names=["tomato_soup_can", "cracker_box", "mustard_bottle", "foam_brick"], seed=1)
        estimates = _estimates(world)
        ids = {o.name: o.instance_id for o in world.oracle.objects()}
        (target,) = [e for e in estimates if e.name == "tomato_soup_can"]
        others = [e for e in estimates if e is not target]
        planner = _planner(world)
        result = grasp_and_place(world.robot, world.workspace, planner, target, object_grasps(target.model, count=100, cache_dir=cache),
                                 others, np.random.default_rng(1))
        assert result.success, (result.reason, result.rejected)
        T_now = world.oracle.T_base_obj(ids["tomato_soup_can"])
        assert np.linalg.norm(T_now[:2, 3] - result.place_pose[:2, 3]) < 0.03
        for o in others:  # the arm and the carried can touched none of them
            assert np.abs(world.oracle.T_base_obj(ids[o.name])[:3, 3] - o.T_base_obj[:3, 3]).max() < 0.005, o.name
        planner.scene.close()


def test_a_grasp_whose_only_approach_collides_is_rejected_before_the_arm_moves(cache):
    with _world(cache) as world:
        robot = world.robot
        world.workspace.present(names=["foam_brick"], seed=1)  # standing upright
        (target,) = _estimates(world)
        assert target.T_base_obj[2, 2] > 0.99
        # an estimated board lying 4 cm above the brick, over the whole approach (not in the world)
        board = world.workspace._catalog.get("cracker_box")
        top = target.T_base_obj[2, 3] + target.model.extents[2] / 2
        T_board = make_transform(np.array([[1.0, 0, 0], [0, 0, -1.0], [0, 1.0, 0]]), [*target.T_base_obj[:2, 3], top + 0.04 + board.extents[1] / 2])
        planner = _planner(world)
        q0, t0, w0 = robot.joint_positions(), world.time, robot.gripper_width()
        result = grasp_and_place(robot, world.workspace, planner, target, [_top_down_grasp(target.model)],
                                 [EstimatedObject("board", board, T_board)], np.random.default_rng(0))
        assert not result.success and result.reason == "collision"
        assert result.grasp_index is None and result.rejected == {"collision": 1}
        assert np.array_equal(robot.joint_positions(), q0) and world.time == t0 and robot.gripper_width() == w0
        # without the board the same grasp is fine (checked, not executed)
        planner.scene.set_objects([target])
        choice, _ = choose_grasp(robot, planner, target, [_top_down_grasp(target.model)], GraspPlaceSettings())
        assert choice is not None and choice.index == 0
        assert world.time == t0
        planner.scene.close()


def test_no_grasps_is_a_reason_too(cache):
    with _world(cache) as world:
        world.workspace.present(names=["foam_brick"], seed=3)
        (target,) = _estimates(world)
        planner = _planner(world)
        result = grasp_and_place(world.robot, world.workspace, planner, target, [], [], np.random.default_rng(0))
        assert (result.success, result.reason) == (False, "no grasp")
        planner.scene.close()


# -- push -------------------------------------------------------------------------------------

def test_push_moves_an_object_and_the_depth_shows_it(cache):
    with _world(cache) as world:
        robot, camera = world.robot, world.camera
        world.workspace.present(names=["foam_brick"], seed=3)
        (target,) = _estimates(world)
        (iid,) = [o.instance_id for o in world.oracle.objects()]
        planner = _planner(world)
        q0 = robot.joint_positions()
        before = camera.capture()
        result = push(robot, world.workspace, planner, target, [], np.random.default_rng(0))
        assert result.executed and result.reason == "ok", result.rejected
        assert result.path.shape[1] == 7 and len(result.path) > 5
        moved = world.oracle.T_base_obj(iid)[:2, 3] - target.T_base_obj[:2, 3]
        assert np.linalg.norm(moved) > 0.04
        assert moved @ result.direction > 0.8 * np.linalg.norm(moved)  # along the push
        # towards the workspace centre (the brick is alone), within the spread (widened by each failed try)
        to_centre = world.workspace.centre[:2] - target.T_base_obj[:2, 3]
        spread = PushSettings().direction_spread_rad * (1 + sum(result.rejected.values()))
        assert result.direction @ to_centre / np.linalg.norm(to_centre) > np.cos(min(np.pi, spread)) - 1e-6
        assert np.abs(robot.joint_positions() - q0).max() < 0.01  # back at the view pose
        after = camera.capture()
        mask = workspace_mask(before.depth, before.K, before.T_base_cam, world.workspace.centre, (0.2, 0.25), 0.3)
        assert mask.mean() > 0.3
        assert scene_changed(before.depth, after.depth, mask)
        assert not scene_changed(after.depth, camera.capture().depth, mask)
        planner.scene.close()
