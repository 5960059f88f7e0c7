"""Push (paper III-D): shove one object across the table, to make a new scene for pose estimation.

The direction is random about the one from the object's estimated centre towards
the centroid of the other objects (or the workspace centre when it is alone),
so pushes gather objects into clutter rather than off the table. The line of
the push passes the object's centre at a random lateral offset (a random radius
about the centre). The hand points down with the fingers closed, just above
the table; it starts behind the object, clear of its estimated footprint, and
moves in a straight line (way points by the robot's inverse kinematics) so that
the object travels about ``push_distance_m``, then retreats straight up and
returns to the view pose. Every move is checked against the estimated scene
before the arm moves; the pushed object itself is only ignored on the push line.

Whether the scene changed is for the caller to see afterwards:
:func:`scene_changed` compares depth images taken from the same view before and
after (pure numpy), and :func:`workspace_mask` limits that to the pixels over the
workspace.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from selfpose.geometry import backproject, make_transform, transform_points
from selfpose.interaction.planning import TABLE, CartesianSettings, EstimatedObject, MotionPlanner, cartesian_line, densify, time_cartesian
from selfpose.interfaces import Robot, Unreachable, Workspace

#: the outcomes of a push
REASONS = ("ok", "no IK", "collision", "no plan")
_STAGE = {"no IK": 1, "collision": 2, "no plan": 3}


@dataclass(frozen=True)
class PushSettings:
    """How :func:`push` chooses and executes a push.

    Attributes:
        push_distance_m: how far the object should travel: the hand moves this far past first contact, metres.
        standoff_m: gap between the fingers and the object's estimated footprint at the start, metres.
        height_m: grasp frame (between the fingertips) above the table during the push, metres;
            the tips reach 7 mm below it and the robot keeps its links 1 cm off the table.
        approach_height_m: the hand comes down to the start from this high above the table, and
            retreats to it, metres; at least ``above_top_m`` over the target's estimated top.
        above_top_m: least height of the approach and retreat above the target's top, metres.
        direction_spread_rad: the direction deviates from the one towards the others by a uniform
            random angle up to this, radians; each failed try widens it by as much again (up to
            the full circle), since a tall object often cannot be pushed towards the robot.
        offset_fraction: the push line passes the centre at a uniform random lateral offset up to
            this fraction of the object's half-width across the push.
        finger_half_depth_m: half the closed fingers' extent along the push (hand x), metres.
        hand_half_depth_m: half the palm's extent along the push (hand x), metres: the start keeps
            the palm, which comes down beside a tall object, ``standoff_m`` clear of it.
        tries: random directions tried before giving up.
        view_joints: (7,) radians to return to; None returns to where the arm started.
        cartesian: the straight-line motions (descent, push, retreat).
    """

    push_distance_m: float = 0.10
    standoff_m: float = 0.03
    height_m: float = 0.025
    approach_height_m: float = 0.12
    above_top_m: float = 0.05
    direction_spread_rad: float = np.pi / 6
    offset_fraction: float = 0.5
    finger_half_depth_m: float = 0.0105
    hand_half_depth_m: float = 0.032
    tries: int = 12
    view_joints: tuple[float, ...] | None = None
    cartesian: CartesianSettings = field(default_factory=lambda: CartesianSettings(speed_m_s=0.05))


@dataclass
class PushResult:
    """How a push ended.

    Attributes:
        executed: True when the arm carried out the push.
        reason: one of :data:`REASONS` (``"ok"`` when executed).
        path: (N, 7) joints of the push line itself (start behind the object to the end), radians;
            None if not executed.
        direction: (2,) unit push direction in the base x-y plane.
        start_m, end_m: (3,) grasp-frame positions at the start and end of the push line, base frame, metres.
        rejected: how many tried directions failed at each stage.
    """

    executed: bool
    reason: str
    path: np.ndarray | None = None
    direction: np.ndarray | None = None
    start_m: np.ndarray | None = None
    end_m: np.ndarray | None = None
    rejected: dict[str, int] = field(default_factory=dict)


def push_direction(centre_xy: np.ndarray, goal_xy: np.ndarray, spread_rad: float, rng: np.random.Generator) -> np.ndarray:
    """(2,) unit direction from ``centre_xy`` towards ``goal_xy`` (both (2,), metres), turned by a random angle up to ``spread_rad``."""
    d = np.asarray(goal_xy, dtype=np.float64) - np.asarray(centre_xy, dtype=np.float64)
    heading = np.arctan2(d[1], d[0]) if np.linalg.norm(d) > 1e-6 else rng.uniform(-np.pi, np.pi)
    heading += rng.uniform(-spread_rad, spread_rad)
    return np.array([np.cos(heading), np.sin(heading)])


def hand_down(direction_xy: np.ndarray, position: np.ndarray) -> np.ndarray:
    """Grasp-frame pose (4, 4): approach straight down, hand x against ``direction_xy`` (2,), at ``position`` (3,) metres.

    The hand's x points backwards, so the wrist camera (mounted on the hand's +x side) trails
    behind the push.
    """
    x = -np.array([direction_xy[0], direction_xy[1], 0.0])
    z = np.array([0.0, 0.0, -1.0])
    return make_transform(np.stack([x, np.cross(z, x), z], axis=1), position)


def push(robot: Robot, workspace: Workspace, planner: MotionPlanner, target: EstimatedObject,
         others: Sequence[EstimatedObject], rng: np.random.Generator, settings: PushSettings = PushSettings()) -> PushResult:
    """Push ``target`` (at its estimated pose) towards the others, checked against the estimated scene first.

    Args:
        robot: the arm (only its interface is used).
        workspace: only ``centre`` is read (the goal when the target is alone).
        planner: the motion planner; its scene is rebuilt here from ``target`` and ``others``.
        target: the object to push, at its estimated pose.
        others: the other objects at their estimated poses.
        rng: random direction and offset.
        settings: see :class:`PushSettings`.
    """
    s, ps = settings, planner.settings
    scene = planner.scene
    scene.detach()
    scene.set_fingers(0.0)
    scene.set_objects([*others, target])
    q_home = np.asarray(s.view_joints if s.view_joints is not None else robot.joint_positions(), dtype=np.float64)
    q_now = robot.joint_positions()
    centre = np.asarray(target.T_base_obj[:2, 3], dtype=np.float64)
    goal = np.mean([o.T_base_obj[:2, 3] for o in others], axis=0) if others else np.asarray(workspace.centre)[:2]
    rejected: dict[str, int] = {}
    hull = transform_points(target.T_base_obj, scene.hull(target.model))
    hull_xy = hull[:, :2]
    high = max(s.approach_height_m, float(hull[:, 2].max()) + s.above_top_m)
    for k in range(s.tries):
        d = push_direction(centre, goal, min(np.pi, (k + 1) * s.direction_spread_rad), rng)
        n = np.array([-d[1], d[0]])
        across = np.abs((hull_xy - centre) @ n).max()
        line = centre + rng.uniform(-1.0, 1.0) * s.offset_fraction * across * n
        behind = float(((hull_xy - line) @ -d).max())  # support of the footprint behind the line's point
        start = line - (behind + s.standoff_m + s.hand_half_depth_m) * d
        travel = s.standoff_m + s.hand_half_depth_m - s.finger_half_depth_m + s.push_distance_m
        end = start + travel * d
        outcome = _check_push(robot, planner, target, d, start, end, high, q_now, s)
        if isinstance(outcome, str):
            rejected[outcome] = rejected.get(outcome, 0) + 1
            continue
        plan, descend, line_q, retreat = outcome
        robot.gripper_close()
        robot.execute_trajectory(plan.path, plan.dt)
        robot.execute_trajectory(time_cartesian(descend, high - s.height_m, ps, s.cartesian), ps.dt_s)
        robot.execute_trajectory(time_cartesian(line_q, travel, ps, s.cartesian), ps.dt_s)
        robot.execute_trajectory(time_cartesian(retreat, high - s.height_m, ps, s.cartesian), ps.dt_s)
        # the pushed object is somewhere below the hand now (it may have tipped over): the way
        # home rises from above it, so only the others are obstacles
        scene.set_objects(others)
        back = planner.plan(robot.joint_positions(), q_home)
        if back.ok:
            robot.execute_trajectory(back.path, back.dt)
        return PushResult(True, "ok", line_q, d, np.array([*start, s.height_m]), np.array([*end, s.height_m]), rejected)
    reason = max(rejected, key=lambda r: _STAGE[r]) if rejected else "no IK"
    return PushResult(False, reason, rejected=rejected)


def _check_push(robot: Robot, planner: MotionPlanner, target: EstimatedObject, d: np.ndarray, start: np.ndarray,
                end: np.ndarray, high: float, q_now: np.ndarray, s: PushSettings):
    """(plan to above the start, descent, push line, retreat) joints for one push, or the reason it fails."""
    scene, step = planner.scene, planner.settings.check_step_rad
    T_above = hand_down(d, [*start, high])
    T_start = hand_down(d, [*start, s.height_m])
    T_end = hand_down(d, [*end, s.height_m])
    T_retreat = hand_down(d, [*end, high])
    try:
        q_above = robot.inverse_kinematics(T_above, frame="grasp", q_start=q_now)
    except Unreachable:
        return "no IK"
    descend = cartesian_line(robot, T_above, T_start, q_above, s.cartesian)
    if descend is None:
        return "no IK"
    line = cartesian_line(robot, T_start, T_end, descend[-1], s.cartesian)
    if line is None:
        return "no IK"
    retreat = cartesian_line(robot, T_end, T_retreat, line[-1], s.cartesian)
    if retreat is None:
        return "no IK"
    if not scene.path_is_free(densify(descend, step)):
        return "collision"
    # the push line touches the target by design, the retreat rises from beside it
    if not scene.path_is_free(densify(np.vstack([line, retreat]), step), ignore=(target.name, TABLE)):
        return "collision"
    plan = planner.plan(q_now, q_above)
    if not plan.ok:
        return "no plan"
    return plan, descend, line, retreat


# -- did the scene change? --------------------------------------------------------------------

@dataclass(frozen=True)
class ChangeSettings:
    """When two depth images of the same view show a changed scene.

    Attributes:
        depth_change_m: a pixel changed when its depth moved by more than this, metres (well above
            the sensor's noise: 4 mm σ at 1 m).
        min_changed_fraction: the scene changed when more than this fraction of the compared pixels did.
        min_valid_fraction: compare only when at least this fraction of the pixels is valid in both.
    """

    depth_change_m: float = 0.01
    min_changed_fraction: float = 0.005
    min_valid_fraction: float = 0.2


def changed_fraction(depth_before: np.ndarray, depth_after: np.ndarray, mask: np.ndarray | None = None,
                     settings: ChangeSettings = ChangeSettings()) -> tuple[float, float]:
    """(changed, valid) fractions of the pixels of two depth images (H, W) metres (0 = invalid) inside ``mask`` (H, W) bool.

    ``valid`` is the share of the masked pixels measured in both images; ``changed`` the share of
    those whose depth moved by more than ``depth_change_m``.
    """
    a = np.asarray(depth_before, dtype=np.float64)
    b = np.asarray(depth_after, dtype=np.float64)
    if a.shape != b.shape:
        raise ValueError(f"depth images differ in shape: {a.shape} vs {b.shape}")
    region = np.ones(a.shape, dtype=bool) if mask is None else np.asarray(mask, dtype=bool)
    both = region & (a > 0) & (b > 0)
    total = int(region.sum())
    if total == 0 or not both.any():
        return 0.0, 0.0
    changed = both & (np.abs(a - b) > settings.depth_change_m)
    return float(changed.sum() / both.sum()), float(both.sum() / total)


def scene_changed(depth_before: np.ndarray, depth_after: np.ndarray, mask: np.ndarray | None = None,
                  settings: ChangeSettings = ChangeSettings()) -> bool:
    """True when the depth images (H, W) metres of one view, before and after, show a changed scene.

    Pixels inside ``mask`` (H, W) bool (default: all; see :func:`workspace_mask`) that are valid
    in both are compared; with too few valid pixels the answer is False (no evidence).
    """
    changed, valid = changed_fraction(depth_before, depth_after, mask, settings)
    return valid >= settings.min_valid_fraction and changed > settings.min_changed_fraction


def workspace_mask(depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, centre: np.ndarray,
                   half_extent_m: tuple[float, float], max_height_m: float, min_height_m: float = -np.inf) -> np.ndarray:
    """(H, W) bool: the pixels of a depth image (H, W) metres whose points lie over the workspace area.

    The area is ``centre`` (3,) ± ``half_extent_m`` (x, y) in the base frame, up to
    ``max_height_m`` above the table (and from ``min_height_m``); ``K`` (3, 3) and ``T_base_cam`` (4, 4) are the frame's.
    Invalid pixels (depth 0) are outside.
    """
    pts = backproject(depth, K).reshape(-1, 3)
    base = transform_points(T_base_cam, pts).reshape(*np.shape(depth), 3)
    c = np.asarray(centre, dtype=np.float64)
    hx, hy = half_extent_m
    return ((np.asarray(depth) > 0) & (np.abs(base[..., 0] - c[0]) <= hx) & (np.abs(base[..., 1] - c[1]) <= hy)
            & (base[..., 2] <= max_height_m) & (base[..., 2] >= min_height_m))
