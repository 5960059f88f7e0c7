"""Grasp-and-place (paper III-D): pick an object at its estimated pose, show its other side, put it down elsewhere.

Everything goes through the :class:`~selfpose.interfaces.Robot` interface and
the pipeline's own collision model (:class:`~selfpose.interaction.planning.CollisionScene`),
built from the objects *as estimated*; nothing here sees the world's truth.

Steps (:func:`grasp_and_place`):

1. Transform the object's precomputed grasps by its estimated pose; order them by
   a mix of antipodal quality and how vertical the approach is (top-down grasps
   are the ones that rarely sweep the hand through neighbours).
2. For each grasp (and its half-turn twin about the approach axis: the hand is
   symmetric, and the twin puts the wrist camera on the other side), before the
   arm moves: inverse kinematics of the pre-grasp (``pregrasp_distance_m`` back
   along the approach) and of the straight approach and lift lines; the fingers
   open, the pre-grasp checked against every estimated object, the approach
   against all but the grasped one, the lift with the object in the hand; then a
   planned path from where the arm is to the pre-grasp. The first grasp that
   passes is executed. So a grasp whose only approach collides with another
   object is rejected with ``"collision"`` before anything moves.
3. Plan to the pre-grasp, approach in a straight line, close, lift
   ``lift_height_m`` straight up; the fingers must not have closed on nothing
   (``"slipped"``).
4. Turn the last joint by ``rotate_rad`` (the paper turns the object in hand to
   show its other side).
5. Place at a random free spot of the workspace area (its footprint clear of the
   others' estimated footprints by ``place_gap_m``), turned about the vertical by
   a random yaw: plan to above it, lower, open, retreat straight up, return to the
   view pose. When no spot is reachable the object goes back where it came from
   (``"placed off"``).
   Or, given a :class:`Bin` (the grasping trials' place goal), drop it there: plan
   to a hand pose that holds the object's middle over the bin's middle, its
   lowest point ``Bin.drop_clearance_m`` above the rim, open, return to the view
   pose. The bin is an obstacle throughout, as a solid box of its outer size
   (the arm and the held object pass over its rim, never into it). When no drop
   pose is reachable the object goes back where it came from (``"no drop"``).
   Where the object then lands the pipeline cannot see; the grasping experiment
   asks the world.

Every failure carries one of :data:`REASONS`.
"""

from __future__ import annotations

import time
from collections import Counter
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np
from shapely.geometry import MultiPoint, Polygon, box

from selfpose.geometry import invert, make_transform, transform_points
from selfpose.interaction.grasps import Grasp, grasps_in_base
from selfpose.interaction.planning import OPEN_WIDTH_M, TABLE, CartesianSettings, EstimatedObject, MotionPlanner, PlanResult, cartesian_line, densify, time_cartesian, timed_line
from selfpose.interfaces import Robot, Unreachable, Workspace
from selfpose.objects.model import Material, ObjectModel
from selfpose.rotations import rot_z

#: the outcomes of a grasp-and-place, "ok" first; a failure is the furthest stage the best grasp reached
REASONS = ("ok", "no grasp", "no IK", "collision", "no plan", "slipped", "placed off", "no drop")
#: the name of the bin among the collision scene's obstacles
BIN = "bin"
#: how far each failing stage got, to report the most telling failure over all grasps tried
_STAGE = {"no IK": 1, "collision": 2, "no plan": 3}


@dataclass(frozen=True)
class GraspPlaceSettings:
    """How :func:`grasp_and_place` chooses, executes and places.

    Attributes:
        pregrasp_distance_m: pre-grasp pose this far back along the approach axis, metres.
        lift_height_m: straight lift after closing, and the height above the place pose the
            object is carried to before lowering, metres.
        vertical_weight: weight of approach verticality (1 = straight down) against grasp
            quality in the ordering score, in [0, 1].
        min_verticality: skip grasps whose approach has less downward component than this
            (cosine of the angle to straight down; 0 rules out approaches from below).
        max_candidates: grasps checked (IK and collisions) before giving up.
        max_plans: grasps for which a path to the pre-grasp is planned before giving up.
        held_width_m: after closing, a gripper narrower than this closed on nothing, metres.
        grasp_force_n: grasp force, newtons (None: the robot's default).
        rotate_rad: turn of the last joint after lifting, radians (the paper shows the object's
            other side); 0 skips it.
        place_margin_m: the area to place in is the workspace's (``Workspace.centre`` ± ``half_extent``)
            shrunk by this, metres.
        place_gap_m: least gap between the placed object's footprint and the others', metres.
        spot_draws: random place spots drawn and checked against the footprints (cheap).
        place_tries: spots with free footprints then checked by IK, collisions and planning.
        place_yaw_rad: the placed object turns about the vertical by a random angle up to this, radians.
        release_height_m: the object's lowest point above the table when the fingers open, metres.
        view_joints: (7,) radians to return to at the end; None returns to where the arm started.
        cartesian: the straight-line motions (approach, lift, lowering, retreat).
    """

    pregrasp_distance_m: float = 0.10
    lift_height_m: float = 0.15
    vertical_weight: float = 0.5
    min_verticality: float = 0.0
    max_candidates: int = 40
    max_plans: int = 3
    held_width_m: float = 0.003
    grasp_force_n: float | None = None
    rotate_rad: float = np.pi / 2
    place_margin_m: float = 0.0
    place_gap_m: float = 0.02
    spot_draws: int = 500
    place_tries: int = 10
    place_yaw_rad: float = np.pi / 2
    release_height_m: float = 0.005
    view_joints: tuple[float, ...] | None = None
    cartesian: CartesianSettings = field(default_factory=CartesianSettings)


@dataclass(frozen=True)
class Bin:
    """An open box to drop picked objects into: where it stands is what the cell's installer measured, a setting.

    Nothing about the bin is perceived; a real cell would write these numbers in its
    configuration once, as the simulated one does in ``world.config.BinConfig``.

    Attributes:
        centre_m: (x, y) of the bin's middle on the table top, base frame, metres.
        inner_size_m: (x, y) inside sizes, metres.
        height_m: rim above the table top, metres.
        wall_m: wall thickness, metres.
        drop_clearance_m: the held object's lowest point this far above the rim when the fingers open, metres.
        drop_yaws_rad: turns of the hand about the vertical (from how it holds the object after the
            lift) tried in order for a reachable drop pose, radians.
    """

    centre_m: tuple[float, float]
    inner_size_m: tuple[float, float]
    height_m: float
    wall_m: float = 0.01
    drop_clearance_m: float = 0.03
    drop_yaws_rad: tuple[float, ...] = (0.0, np.pi / 4, -np.pi / 4, np.pi / 2, -np.pi / 2)

    @property
    def outer_size_m(self) -> tuple[float, float, float]:
        """(x, y, z) outer sizes, metres."""
        return (self.inner_size_m[0] + 2 * self.wall_m, self.inner_size_m[1] + 2 * self.wall_m, self.height_m)

    def obstacle(self) -> EstimatedObject:
        """The bin for the collision scene: a solid box of its outer size standing on the table."""
        return EstimatedObject(BIN, box_model(BIN, self.outer_size_m), make_transform(np.eye(3), [*self.centre_m, self.height_m / 2]))

    def holds(self, points: np.ndarray) -> np.ndarray:
        """Which of ``points`` (N, 3) base frame, metres, lie inside the bin: within its inner walls, below its rim. (N,) bool."""
        pts = np.atleast_2d(np.asarray(points, dtype=np.float64))
        d = np.abs(pts[:, :2] - np.asarray(self.centre_m))
        return (d[:, 0] <= self.inner_size_m[0] / 2) & (d[:, 1] <= self.inner_size_m[1] / 2) & (pts[:, 2] <= self.height_m)


def box_model(name: str, size: Sequence[float]) -> ObjectModel:
    """A plain box (x, y, z) metres centred at its origin, as an :class:`ObjectModel` for the collision scene."""
    h = np.asarray(size, dtype=np.float64) / 2
    corners = np.array([[x, y, z] for x in (-1, 1) for y in (-1, 1) for z in (-1, 1)], dtype=np.float64) * h
    # two triangles per side, counter-clockwise seen from outside (corner index = 4x + 2y + z)
    faces = np.array([[0, 1, 3], [0, 3, 2], [4, 6, 7], [4, 7, 5], [0, 4, 5], [0, 5, 1],
                      [2, 3, 7], [2, 7, 6], [0, 2, 6], [0, 6, 4], [1, 5, 7], [1, 7, 3]])
    normals = corners / np.linalg.norm(corners, axis=1, keepdims=True)
    grey = Material(vertex_colors=np.full((8, 3), 128, np.uint8))
    return ObjectModel(name, corners, faces, normals, None, grey, grey, size=np.asarray(size, dtype=np.float64))


@dataclass
class InteractionResult:
    """How a grasp-and-place ended.

    Attributes:
        success: True when the object was picked, turned and placed at a new free spot (or dropped over the bin).
        reason: one of :data:`REASONS` (``"ok"`` on success).
        times: seconds per stage: ``select`` (IK and collision checks), ``plan``, ``execute``, ``total``.
        grasp_index: index into the given grasps of the one executed (None if none was).
        place_pose: (4, 4) intended ``T_base_obj`` of the placed object (None if not placed; over the bin, where it was let go).
        rejected: how many grasp candidates failed at each stage (``"no IK"``, ``"collision"``, ...).
        rotated_rad: the in-hand turn of the last joint that was executed, radians.
        width_m: gripper width after closing, metres (NaN if it never closed).
        returned: True when the arm got back to the view pose (a path home was found).
    """

    success: bool
    reason: str
    times: dict[str, float]
    grasp_index: int | None = None
    place_pose: np.ndarray | None = None
    rejected: dict[str, int] = field(default_factory=dict)
    rotated_rad: float = 0.0
    width_m: float = float("nan")
    returned: bool = False


@dataclass
class GraspChoice:
    """A grasp checked before the arm moves: every joint path needed to pick the object up.

    Attributes:
        index: index into the grasps given.
        T_base_grasp: (4, 4) grasp pose in the base frame (possibly the half-turn twin), metres.
        T_grasp_obj: (4, 4) the object in the grasp frame, metres.
        to_pregrasp: the planned path from the current joints to the pre-grasp.
        approach: (N, 7) joints from the pre-grasp to the grasp, radians (untimed, N ≥ 2).
        lift: (M, 7) joints from the grasp straight up by the lift height, radians (untimed).
    """

    index: int
    T_base_grasp: np.ndarray
    T_grasp_obj: np.ndarray
    to_pregrasp: PlanResult
    approach: np.ndarray
    lift: np.ndarray


# -- ordering and geometry -------------------------------------------------------------------

def verticality(T_base_grasp: np.ndarray) -> np.ndarray:
    """Cosine between the approach axes (z) of grasp poses (N, 4, 4) and straight down: (N,), 1 = top-down."""
    return -np.asarray(T_base_grasp)[..., 2, 2]


def grasp_order(T_base_grasp: np.ndarray, quality: np.ndarray, settings: GraspPlaceSettings) -> np.ndarray:
    """Indices of the grasps (N, 4, 4) to try, best first, without those approaching from below ``min_verticality``."""
    v = verticality(T_base_grasp)
    w = settings.vertical_weight
    score = (1 - w) * np.asarray(quality, dtype=np.float64) + w * np.clip(v, 0.0, 1.0)
    order = np.argsort(-score, kind="stable")
    return order[v[order] >= settings.min_verticality]


def translated(T: np.ndarray, offset: Sequence[float]) -> np.ndarray:
    """``T`` (4, 4) moved by ``offset`` (3,) metres in the base frame."""
    out = np.array(T, dtype=np.float64)
    out[:3, 3] += np.asarray(offset, dtype=np.float64)
    return out


def along_approach(T_base_grasp: np.ndarray, distance_m: float) -> np.ndarray:
    """The grasp pose (4, 4) moved ``distance_m`` metres along its own approach axis (negative: back)."""
    return T_base_grasp @ make_transform(np.eye(3), [0.0, 0.0, distance_m])


def footprint(hull: np.ndarray, T_base_obj: np.ndarray) -> Polygon:
    """The table footprint (a convex polygon in base x, y, metres) of hull vertices (N, 3) at ``T_base_obj``."""
    return MultiPoint(transform_points(T_base_obj, hull)[:, :2]).convex_hull


def place_pose(hull: np.ndarray, T_base_obj: np.ndarray, xy: Sequence[float], yaw_rad: float, release_height_m: float) -> np.ndarray:
    """``T_base_obj`` (4, 4) turned by ``yaw_rad`` about the vertical, moved to ``xy`` (2,), lowest point ``release_height_m`` above the table.

    The object keeps its tilt (it rested that way), so it stands as stably as before.
    """
    R = rot_z(yaw_rad) @ np.asarray(T_base_obj)[:3, :3]
    T = make_transform(R, [xy[0], xy[1], 0.0])
    low = transform_points(T, hull)[:, 2].min()
    T[2, 3] = release_height_m - low
    return T


# -- the interaction ------------------------------------------------------------------------

def grasp_and_place(robot: Robot, workspace: Workspace, planner: MotionPlanner, target: EstimatedObject,
                    grasps: Sequence[Grasp], others: Sequence[EstimatedObject], rng: np.random.Generator,
                    settings: GraspPlaceSettings = GraspPlaceSettings(), into_bin: Bin | None = None) -> InteractionResult:
    """Pick ``target`` with one of ``grasps``, turn it in the hand, place it at a random free spot (or drop it into ``into_bin``).

    Args:
        robot: the arm (only its interface is used).
        workspace: where objects are; only ``centre`` and ``half_extent`` are read (the area to place in).
        planner: the motion planner; its scene is rebuilt here from ``target`` and ``others``.
        target: the object to pick, at its estimated pose.
        grasps: its precomputed grasps in the object frame.
        others: the other objects at their estimated poses (names distinct from the target's).
        rng: random place spots and yaws.
        settings: see :class:`GraspPlaceSettings`.
        into_bin: drop the object over this bin instead of placing it on the table (None: place).
    """
    t0 = time.perf_counter()
    times = {"select": 0.0, "plan": 0.0, "execute": 0.0, "total": 0.0}
    scene = planner.scene
    fixed = [into_bin.obstacle()] if into_bin is not None else []
    q_home = np.asarray(settings.view_joints if settings.view_joints is not None else robot.joint_positions(), dtype=np.float64)

    def done(success: bool, reason: str, **kw) -> InteractionResult:
        times["total"] = time.perf_counter() - t0
        return InteractionResult(success, reason, times, **kw)

    scene.detach()
    scene.set_fingers(OPEN_WIDTH_M)
    scene.set_objects([*others, target, *fixed])
    choice, rejected = choose_grasp(robot, planner, target, grasps, settings, times)
    if choice is None:
        reason = max(rejected, key=lambda r: _STAGE.get(r, 0)) if rejected else "no grasp"
        scene.set_objects([*others, target, *fixed])
        return done(False, reason, rejected=dict(rejected))
    kw = {"grasp_index": choice.index, "rejected": dict(rejected)}
    s, ps = settings, planner.settings

    # -- pick -----------------------------------------------------------------------------
    t = time.perf_counter()
    robot.gripper_open()
    robot.execute_trajectory(choice.to_pregrasp.path, choice.to_pregrasp.dt)
    robot.execute_trajectory(time_cartesian(choice.approach, s.pregrasp_distance_m, ps, s.cartesian), ps.dt_s)
    width = robot.gripper_close(s.grasp_force_n)
    kw["width_m"] = width
    if width < s.held_width_m:
        robot.gripper_open()
        robot.execute_trajectory(time_cartesian(choice.approach[::-1], s.pregrasp_distance_m, ps, s.cartesian), ps.dt_s)
        times["execute"] += time.perf_counter() - t
        scene.set_objects([*others, target, *fixed])
        kw["returned"] = _return(robot, planner, q_home, times)
        return done(False, "slipped", **kw)
    robot.execute_trajectory(time_cartesian(choice.lift, s.lift_height_m, ps, s.cartesian), ps.dt_s)
    times["execute"] += time.perf_counter() - t
    scene.set_objects([*others, *fixed])
    scene.set_fingers(width)
    scene.attach(target.model, choice.T_grasp_obj)
    if robot.gripper_width() < s.held_width_m:
        scene.detach()
        scene.set_fingers(OPEN_WIDTH_M)
        robot.gripper_open()
        kw["returned"] = _return(robot, planner, q_home, times)
        return done(False, "slipped", **kw)

    # -- show the other side --------------------------------------------------------------
    q = robot.joint_positions()
    q_turn, turned = _turned(q, planner, s.rotate_rad)
    if turned:
        t = time.perf_counter()
        robot.execute_trajectory(timed_line(q, q_turn, ps), ps.dt_s)
        times["execute"] += time.perf_counter() - t
        kw["rotated_rad"] = turned

    # -- place ----------------------------------------------------------------------------
    q = robot.joint_positions()
    if into_bin is not None:
        t = time.perf_counter()
        drop = _find_drop(robot, planner, target, choice, into_bin, q)
        times["select"] += time.perf_counter() - t
        if drop is not None:
            success, reason, placed = _drop(robot, planner, drop, others, fixed, q_home, times, settings)
            return done(success, reason, **kw, **placed)
    t = time.perf_counter()
    found = _find_place(robot, workspace, planner, target, choice, others, q, rng, settings) if into_bin is None else None
    times["select"] += time.perf_counter() - t
    placed_off = found is None
    missed = "no drop" if into_bin is not None else "placed off"
    if placed_off:  # put it back where it came from: that spot was free and is reachable
        found = _return_spot(robot, planner, target, choice, q, settings)
    if found is None:
        # nowhere to go: turn back, lower it where the lift began, straight down, and let go
        if turned:
            robot.execute_trajectory(timed_line(robot.joint_positions(), choice.lift[-1], ps), ps.dt_s)
        robot.execute_trajectory(time_cartesian(choice.lift[::-1], s.lift_height_m, ps, s.cartesian), ps.dt_s)
        robot.gripper_open()
        scene.detach()
        robot.execute_trajectory(time_cartesian(choice.lift, s.lift_height_m, ps, s.cartesian), ps.dt_s)
        scene.set_fingers(OPEN_WIDTH_M)
        scene.set_objects([*others, target, *fixed])
        kw["returned"] = _return(robot, planner, q_home, times)
        return done(False, missed, **kw)
    T_place, plan, lower = found
    times["plan"] += plan.time_s
    t = time.perf_counter()
    robot.execute_trajectory(plan.path, plan.dt)
    if robot.gripper_width() < s.held_width_m:
        reason = "slipped"
    else:
        reason = missed if placed_off else "ok"
    robot.execute_trajectory(time_cartesian(lower, s.lift_height_m, ps, s.cartesian), ps.dt_s)
    robot.gripper_open()
    scene.detach()
    scene.set_fingers(OPEN_WIDTH_M)
    placed = EstimatedObject(target.name, target.model, T_place)
    scene.set_objects([*others, placed, *fixed])
    robot.execute_trajectory(time_cartesian(lower[::-1], s.lift_height_m, ps, s.cartesian), ps.dt_s)
    times["execute"] += time.perf_counter() - t
    kw["returned"] = _return(robot, planner, q_home, times)
    return done(reason == "ok", reason, place_pose=T_place, **kw)


def choose_grasp(robot: Robot, planner: MotionPlanner, target: EstimatedObject, grasps: Sequence[Grasp],
                 settings: GraspPlaceSettings, times: dict[str, float] | None = None) -> tuple[GraspChoice | None, Counter]:
    """The first grasp (in :func:`grasp_order`) whose pre-grasp, approach and lift are reachable and free, with a planned path.

    Nothing moves. The planner's scene must hold the target and the other objects with the
    fingers open. Returns (the choice or None, how many candidates failed at each stage).
    """
    times = times if times is not None else {"select": 0.0, "plan": 0.0}
    rejected: Counter = Counter()
    if len(grasps) == 0:
        return None, rejected
    s = settings
    q_now = robot.joint_positions()
    T_all = grasps_in_base(grasps, target.T_base_obj)
    order = grasp_order(T_all, np.array([g.quality for g in grasps]), s)
    hand_x = robot.forward_kinematics(q_now, frame="grasp")[:3, 0]
    plans = 0
    for index in order[: s.max_candidates]:
        t = time.perf_counter()
        T = T_all[index]
        twin = T @ make_transform(rot_z(np.pi), np.zeros(3))
        # the twin that turns the wrist less first
        variants = [T, twin] if T[:3, 0] @ hand_x >= 0 else [twin, T]
        best, checked = None, None
        for T_grasp in variants:
            outcome = _check_grasp(robot, planner, target, T_grasp, q_now, s)
            if isinstance(outcome, str):
                best = outcome if best is None or _STAGE[outcome] > _STAGE[best] else best
                continue
            checked = (T_grasp, *outcome)
            break
        times["select"] += time.perf_counter() - t
        if checked is None:
            rejected[best] += 1
            continue
        T_grasp, approach, lift = checked
        if plans >= s.max_plans:
            break
        plans += 1
        plan = planner.plan(q_now, approach[0])
        times["plan"] += plan.time_s
        if not plan.ok:
            rejected["no plan"] += 1
            continue
        T_grasp_obj = invert(T_grasp) @ target.T_base_obj
        return GraspChoice(int(index), T_grasp, T_grasp_obj, plan, approach, lift), rejected
    return None, rejected


def _check_grasp(robot: Robot, planner: MotionPlanner, target: EstimatedObject, T_grasp: np.ndarray,
                 q_now: np.ndarray, s: GraspPlaceSettings):
    """(approach (N, 7), lift (M, 7)) joints for one grasp pose, or the reason it fails."""
    scene = planner.scene
    T_pre = along_approach(T_grasp, -s.pregrasp_distance_m)
    try:
        q_pre = robot.inverse_kinematics(T_pre, frame="grasp", q_start=q_now)
    except Unreachable:
        return "no IK"
    if not scene.is_free(q_pre):
        return "collision"
    approach = cartesian_line(robot, T_pre, T_grasp, q_pre, s.cartesian)
    if approach is None:
        return "no IK"
    step = planner.settings.check_step_rad
    if not scene.path_is_free(densify(approach, step), ignore=(target.name,)):
        return "collision"
    lift = cartesian_line(robot, T_grasp, translated(T_grasp, [0.0, 0.0, s.lift_height_m]), approach[-1], s.cartesian)
    if lift is None:
        return "no IK"
    # the lift carries the object: it is checked in the hand, against the others
    scene.attach(target.model, invert(T_grasp) @ target.T_base_obj)
    try:
        free = scene.path_is_free(densify(lift, step), ignore=(target.name, TABLE))
    finally:
        scene.detach()
    if not free:
        return "collision"
    return approach, lift


def _turned(q: np.ndarray, planner: MotionPlanner, angle: float) -> tuple[np.ndarray, float]:
    """Joints with the last joint turned by ±``angle`` (whichever fits the limits and is free), and the turn made."""
    if angle == 0:
        return q, 0.0
    for a in (angle, -angle):
        q_turn = q.copy()
        q_turn[6] += a
        if planner.lower[6] <= q_turn[6] <= planner.upper[6] and \
                planner.scene.path_is_free(densify(np.stack([q, q_turn]), planner.settings.check_step_rad)):
            return q_turn, a
    return q, 0.0


def _place_at(robot: Robot, planner: MotionPlanner, choice: GraspChoice, T_place: np.ndarray, q: np.ndarray,
              s: GraspPlaceSettings):
    """(plan to above the place, lowering joints (N, 7)) to put the held object at ``T_place`` (4, 4), or None.

    The planner's scene must hold the others and the object in the hand.
    """
    scene = planner.scene
    T_grasp = T_place @ invert(choice.T_grasp_obj)
    T_above = translated(T_grasp, [0.0, 0.0, s.lift_height_m])
    try:
        q_above = robot.inverse_kinematics(T_above, frame="grasp", q_start=q)
    except Unreachable:
        return None
    lower = cartesian_line(robot, T_above, T_grasp, q_above, s.cartesian)
    if lower is None or not scene.path_is_free(densify(lower, planner.settings.check_step_rad), ignore=(TABLE,)):
        return None
    plan = planner.plan(q, q_above)
    return (plan, lower) if plan.ok else None


def _find_place(robot: Robot, workspace: Workspace, planner: MotionPlanner, target: EstimatedObject, choice: GraspChoice,
                others: Sequence[EstimatedObject], q: np.ndarray, rng: np.random.Generator, s: GraspPlaceSettings):
    """(T_place (4, 4), plan, lowering joints) for a random free, reachable spot in the workspace area, or None."""
    scene = planner.scene
    hull = scene.hull(target.model)
    cx, cy = np.asarray(workspace.centre, dtype=np.float64)[:2]
    hx, hy = np.asarray(workspace.half_extent, dtype=np.float64) - s.place_margin_m
    area = box(cx - hx, cy - hy, cx + hx, cy + hy)
    taken = [footprint(scene.hull(o.model), o.T_base_obj).buffer(s.place_gap_m) for o in others]
    tries = 0
    for _ in range(s.spot_draws):
        xy = rng.uniform([cx - hx, cy - hy], [cx + hx, cy + hy])
        yaw = rng.uniform(-s.place_yaw_rad, s.place_yaw_rad)
        T_place = place_pose(hull, target.T_base_obj, xy, yaw, s.release_height_m)
        fp = footprint(hull, T_place)
        if not area.contains(fp) or any(fp.intersects(t) for t in taken):
            continue
        found = _place_at(robot, planner, choice, T_place, q, s)
        if found is not None:
            return (T_place, *found)
        tries += 1
        if tries >= s.place_tries:
            break
    return None


def _find_drop(robot: Robot, planner: MotionPlanner, target: EstimatedObject, choice: GraspChoice, into_bin: Bin,
               q: np.ndarray):
    """(T_base_obj (4, 4) where the object is let go, plan there) over the bin's middle, or None when none is reachable.

    The hand keeps how it holds the object after the lift, turned about the vertical by each of
    ``into_bin.drop_yaws_rad`` in turn. The planner's scene must hold the others, the bin and the
    object in the hand.
    """
    hull = planner.scene.hull(target.model)
    R_now = robot.forward_kinematics(q, frame="grasp")[:3, :3]
    R_grasp_obj = choice.T_grasp_obj[:3, :3]
    for yaw in into_bin.drop_yaws_rad:
        R_base_obj = rot_z(yaw) @ R_now @ R_grasp_obj
        v = hull @ R_base_obj.T
        middle = 0.5 * (v.min(axis=0) + v.max(axis=0))
        t = np.array([into_bin.centre_m[0] - middle[0], into_bin.centre_m[1] - middle[1],
                      into_bin.height_m + into_bin.drop_clearance_m - v[:, 2].min()])
        T_obj = make_transform(R_base_obj, t)
        T_grasp = T_obj @ invert(choice.T_grasp_obj)
        try:
            q_drop = robot.inverse_kinematics(T_grasp, frame="grasp", q_start=q)
        except Unreachable:
            continue
        plan = planner.plan(q, q_drop)
        if plan.ok:
            return T_obj, plan
    return None


def _drop(robot: Robot, planner: MotionPlanner, drop, others: Sequence[EstimatedObject], fixed: Sequence[EstimatedObject],
          q_home: np.ndarray, times: dict[str, float], s: GraspPlaceSettings) -> tuple[bool, str, dict]:
    """Carry the held object over the bin, let go, go back to the view pose: (success, reason, result fields)."""
    T_obj, plan = drop
    scene = planner.scene
    times["plan"] += plan.time_s
    t = time.perf_counter()
    robot.execute_trajectory(plan.path, plan.dt)
    held = robot.gripper_width() >= s.held_width_m
    robot.gripper_open()
    times["execute"] += time.perf_counter() - t
    scene.detach()
    scene.set_fingers(OPEN_WIDTH_M)
    scene.set_objects([*others, *fixed])
    returned = _return(robot, planner, q_home, times)
    return held, "ok" if held else "slipped", {"place_pose": T_obj, "returned": returned}


def _return_spot(robot: Robot, planner: MotionPlanner, target: EstimatedObject, choice: GraspChoice, q: np.ndarray,
                 s: GraspPlaceSettings):
    """(T_place, plan, lowering joints) putting the object back at its estimated pose, or None."""
    hull = planner.scene.hull(target.model)
    T_place = place_pose(hull, target.T_base_obj, target.T_base_obj[:2, 3], 0.0, s.release_height_m)
    found = _place_at(robot, planner, choice, T_place, q, s)
    return None if found is None else (T_place, *found)


def _return(robot: Robot, planner: MotionPlanner, q_home: np.ndarray, times: dict[str, float]) -> bool:
    """Plan back to the view pose and go there; False (and the arm stays) when no path is found."""
    plan = planner.plan(robot.joint_positions(), q_home)
    times["plan"] += plan.time_s
    if not plan.ok:
        return False
    t = time.perf_counter()
    robot.execute_trajectory(plan.path, plan.dt)
    times["execute"] += time.perf_counter() - t
    return True
