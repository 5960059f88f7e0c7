"""Joint-space motion planning for the Panda with OMPL, checked against the scene as the pipeline estimates it.

The pipeline keeps its own model of the cell in a private PyBullet client
(DIRECT mode): the Panda from ``pybullet_data/franka_panda/panda.urdf`` (the
model the world uses), the table as a box whose top is the plane z = 0 of the
base frame, a box for the wrist camera's housing at the calibrated hand-eye
transform, and every object *as estimated*: the convex hull of its mesh placed
at its estimated ``T_base_obj``. A grasped object can be attached to the hand.
Nothing here looks at the world's truth; a real robot would run the same code.

:class:`CollisionScene` answers ``is_free(q)`` for arm joints q (7,) radians: no
self-collision (beyond the links that always touch), no link closer to the
table than ``table_clearance_m``, no link or attachment closer to an estimated
object than ``clearance_m``.

:class:`MotionPlanner` plans from ``q_start`` to ``q_goal`` with OMPL (2.0
nanobind bindings) and returns a time-parametrized trajectory for
:meth:`Robot.execute_trajectory <selfpose.interfaces.Robot.execute_trajectory>`:
way points every ``dt_s`` seconds under a trapezoidal speed profile that keeps
every joint below ``joint_speed_rad_s``, every state checked free.

Why RRTConnect by default: ``benchmarks/bench_planning.py`` runs both on the same
20 start/goal pairs among four objects on the table, every straight joint-space
segment blocked (2-core CPU shared with a training job, Python validity checks
at about 0.25 ms each). Measured, one attempt per pair:

==============================  ======  ========  =======  ===============
planner                         solved  median s  p90 s    final path rad
==============================  ======  ========  =======  ===============
RRTConnect 0.3 rad + shortcut   100 %   0.24      0.45     2.11
same + B-spline smoothing       100 %   0.42      0.88     2.15
RRT* 1 s, 0.3 rad + shortcut    85 %    1.12      1.25     2.00
RRT* 3 s, 0.3 rad + shortcut    95 %    3.17      3.35     2.12
RRT* 1 s, OMPL's range          35 %    1.07      1.27     3.09
==============================  ======  ========  =======  ===============

(An earlier run of the same script: RRTConnect 100 % at 0.33 / 0.58 s, RRT* 1 s
40 %, 3 s 80 %: the RRT* rates swing with the machine's load, RRTConnect's do not.)
RRT* spends its whole budget by design (it keeps rewiring towards the optimum),
yet after the same shortcutting its paths are no shorter than RRTConnect's,
which solves every pair in a fraction of the time. So RRTConnect is the default;
RRT* (what the paper runs through MoveIt) is one setting away:
``PlannerSettings(algorithm="rrtstar")``.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import pybullet as p
import pybullet_data
from ompl import base as ob
from ompl import geometric as og
from ompl import util as ou
from scipy.spatial.transform import Rotation, Slerp

from selfpose.geometry import invert, make_transform
from selfpose.interfaces import Robot, Unreachable
from selfpose.objects.model import ObjectModel
from selfpose.rotations import matrix_to_quaternion, quaternion_to_matrix

PANDA_URDF = Path(pybullet_data.getDataPath()) / "franka_panda" / "panda.urdf"
#: PyBullet joint indices of the arm and of the two fingers in panda.urdf.
ARM_JOINTS = (0, 1, 2, 3, 4, 5, 6)
FINGER_JOINTS = (9, 10)
#: PyBullet link indices: ``panda_link7``, ``panda_hand``, the fingers, ``panda_grasptarget``; −1 is ``panda_link0``.
LINK7, HAND_LINK, GRASP_LINK = 6, 8, 11
HAND_PARTS = (HAND_LINK, *FINGER_JOINTS)
#: link pairs that touch in every configuration without being parent and child in the URDF
#: (link7 and the hand meet through the massless panda_link8; the two fingers meet when closed).
ALWAYS_TOUCHING = frozenset({(LINK7, HAND_LINK), (HAND_LINK, LINK7), (9, 10), (10, 9)})
#: finger travel of one finger when the gripper is open, metres, and the opening between both.
FINGER_OPEN_M = 0.04
OPEN_WIDTH_M = 2 * FINGER_OPEN_M

#: the name that, in ``ignore``, lets a held object touch the table
TABLE = "table"
PLANNERS = ("rrtconnect", "rrtstar")
REASONS = ("ok", "start in collision", "goal in collision", "no plan")


@dataclass(frozen=True)
class EstimatedObject:
    """An object as the pipeline believes it is: its catalog name, model and estimated pose.

    Attributes:
        name: a key for the object (catalog name, or name plus an index when there are several).
        model: its geometry; vertices in the object frame, metres.
        T_base_obj: (4, 4) estimated pose in the robot base frame, metres.
    """

    name: str
    model: ObjectModel
    T_base_obj: np.ndarray


@dataclass(frozen=True)
class SceneSettings:
    """The pipeline's collision model of the cell.

    Attributes:
        clearance_m: least distance between the arm (or a held object) and an estimated object.
            It also absorbs estimation error: a pose off by a few millimetres must not make a
            "free" path collide.
        table_clearance_m: least distance between a link other than the base plate and the table top.
        table_half_extent_m: (x, y) half sizes of the table box; its top is the plane z = 0.
        table_centre_m: (x, y) centre of the table box, base frame.
        table_thickness_m: thickness of the table box below z = 0.
        camera_box_m: (x, y, z) full sizes of the wrist camera's housing in the camera's optical
            frame (a RealSense D415 is 99 × 23 × 20 mm); None leaves it out.
        camera_box_depth_offset_m: how far behind the optical centre (−z of the camera) the
            housing's centre lies.
        held_clearance_m: least distance between a held object and the table or other objects
            while it is carried.
    """

    clearance_m: float = 0.01
    table_clearance_m: float = 0.005
    table_half_extent_m: tuple[float, float] = (1.0, 1.0)
    table_centre_m: tuple[float, float] = (0.4, 0.0)
    table_thickness_m: float = 0.05
    camera_box_m: tuple[float, float, float] | None = (0.099, 0.023, 0.020)
    camera_box_depth_offset_m: float = 0.01
    held_clearance_m: float = 0.005


@dataclass
class _Attachment:
    body: int
    T_hand_body: np.ndarray
    ignore_links: tuple[int, ...]
    clearance_m: float
    table_clearance_m: float


class CollisionScene:
    """The Panda, the table and the estimated objects in a private PyBullet client, for collision queries.

    Args:
        settings: clearances and the table box.
        T_hand_cam: (4, 4) calibrated camera pose in the hand frame (``Robot.T_hand_cam``), for the
            camera housing; None leaves the camera out.
    """

    def __init__(self, settings: SceneSettings = SceneSettings(), T_hand_cam: np.ndarray | None = None):
        self.settings = settings
        self.client = p.connect(p.DIRECT)
        c = self.client
        self.robot = p.loadURDF(str(PANDA_URDF), useFixedBase=True, flags=p.URDF_USE_SELF_COLLISION, physicsClientId=c)
        hx, hy = settings.table_half_extent_m
        half = [hx, hy, settings.table_thickness_m / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        cx, cy = settings.table_centre_m
        self.table = p.createMultiBody(0, col, -1, basePosition=(cx, cy, -settings.table_thickness_m / 2), physicsClientId=c)
        self._hull_shapes: dict[str, int] = {}
        self._hulls: dict[str, np.ndarray] = {}
        self._objects: dict[str, int] = {}
        self._held: _Attachment | None = None
        self._camera: _Attachment | None = None
        self._fingers = FINGER_OPEN_M
        self.checks = 0
        self.set_joints(np.zeros(7))
        T_base_hand = self._link_pose(HAND_LINK)
        self.T_hand_grasp = invert(T_base_hand) @ self._link_pose(GRASP_LINK)
        if T_hand_cam is not None and settings.camera_box_m is not None:
            half = [s / 2 for s in settings.camera_box_m]
            shape = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
            body = p.createMultiBody(0, shape, -1, physicsClientId=c)
            T_cam_box = make_transform(np.eye(3), [0.0, 0.0, -settings.camera_box_depth_offset_m])
            self._camera = _Attachment(body, np.asarray(T_hand_cam, dtype=np.float64) @ T_cam_box,
                                       (LINK7, *HAND_PARTS), settings.clearance_m, settings.table_clearance_m)

    # -- life cycle ----------------------------------------------------------------------
    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __enter__(self) -> CollisionScene:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass

    # -- the scene -----------------------------------------------------------------------
    def hull(self, model: ObjectModel) -> np.ndarray:
        """Vertices (N, 3) of the convex hull of ``model``'s mesh, object frame, metres (cached by content hash)."""
        key = model.content_hash
        if key not in self._hulls:
            self._hulls[key] = model.hull_vertices()
        return self._hulls[key]

    def _shape(self, model: ObjectModel) -> int:
        key = model.content_hash
        if key not in self._hull_shapes:
            self._hull_shapes[key] = p.createCollisionShape(p.GEOM_MESH, vertices=self.hull(model).tolist(),
                                                            physicsClientId=self.client)
        return self._hull_shapes[key]

    def _body(self, model: ObjectModel, T_base_obj: np.ndarray) -> int:
        pos, quat = _pose(T_base_obj)
        return p.createMultiBody(0, self._shape(model), -1, basePosition=pos, baseOrientation=quat, physicsClientId=self.client)

    def set_objects(self, objects: Sequence[EstimatedObject]) -> None:
        """Replace the obstacles by ``objects`` at their estimated poses (names must be unique)."""
        names = [o.name for o in objects]
        if len(set(names)) != len(names):
            raise ValueError(f"object names must be unique, got {names}")
        for body in self._objects.values():
            p.removeBody(body, physicsClientId=self.client)
        self._objects = {o.name: self._body(o.model, o.T_base_obj) for o in objects}

    @property
    def object_names(self) -> list[str]:
        return list(self._objects)

    def attach(self, model: ObjectModel, T_grasp_obj: np.ndarray) -> None:
        """Carry ``model`` in the hand at ``T_grasp_obj`` (4, 4): the object in the grasp frame, metres.

        A held object is checked against the table, the other objects and the arm (not the hand
        and fingers that hold it). Remove it from the obstacles first (:meth:`set_objects`).
        """
        self.detach()
        body = self._body(model, np.eye(4))
        s = self.settings
        self._held = _Attachment(body, self.T_hand_grasp @ np.asarray(T_grasp_obj, dtype=np.float64),
                                 (LINK7, *HAND_PARTS), s.held_clearance_m, s.held_clearance_m)

    def detach(self) -> None:
        if self._held is not None:
            p.removeBody(self._held.body, physicsClientId=self.client)
        self._held = None

    def set_fingers(self, width_m: float) -> None:
        """Set the gripper opening (distance between the fingers, metres) used by the checks."""
        self._fingers = float(np.clip(width_m / 2, 0.0, FINGER_OPEN_M))

    # -- queries -------------------------------------------------------------------------
    def set_joints(self, q: Sequence[float]) -> None:
        c = self.client
        for j, v in zip(ARM_JOINTS, q):
            p.resetJointState(self.robot, j, float(v), physicsClientId=c)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, self._fingers, physicsClientId=c)

    def _link_pose(self, link: int) -> np.ndarray:
        s = p.getLinkState(self.robot, link, computeForwardKinematics=True, physicsClientId=self.client)
        return make_transform(quaternion_to_matrix(s[5]), np.asarray(s[4]))

    def forward(self, q: Sequence[float], link: int = GRASP_LINK) -> np.ndarray:
        """``T_base_link`` (4, 4) of the scene's Panda at joints q (7,) (the URDF chain, as the robot's own)."""
        self.set_joints(q)
        return self._link_pose(link)

    def is_free(self, q: Sequence[float], ignore: Sequence[str] = ()) -> bool:
        """True when joints ``q`` (7,) radians put the arm (and attachments) clear of everything.

        ``ignore`` names estimated objects not to check (the object about to be grasped, during
        the final approach); the name ``"table"`` there lets a held object touch the table
        (lifting it off, putting it down).
        """
        return not self.collisions(q, ignore, first_only=True)

    def collisions(self, q: Sequence[float], ignore: Sequence[str] = (), first_only: bool = False) -> list[str]:
        """What joints ``q`` (7,) collide with: ``"self"``, ``"table"``, object names, ``"camera:<x>"``, ``"held:<x>"``."""
        self.checks += 1
        c, r = self.client, self.robot
        found: list[str] = []
        self.set_joints(q)
        obstacles = {n: b for n, b in self._objects.items() if n not in ignore}
        if any(pt[3] >= 0 for pt in p.getClosestPoints(r, self.table, self.settings.table_clearance_m, physicsClientId=c)):
            found.append("table")
            if first_only:
                return found
        for name, body in obstacles.items():
            if p.getClosestPoints(r, body, self.settings.clearance_m, physicsClientId=c):
                found.append(name)
                if first_only:
                    return found
        p.performCollisionDetection(physicsClientId=c)
        for pt in p.getContactPoints(r, r, physicsClientId=c):
            if (pt[3], pt[4]) not in ALWAYS_TOUCHING and pt[8] < 0:
                found.append("self")
                break
        if found and first_only:
            return found
        attachments = [("camera", self._camera), ("held", self._held)]
        if any(a is not None for _, a in attachments):
            T_base_hand = self._link_pose(HAND_LINK)
            for _, a in attachments:
                if a is not None:
                    pos, quat = _pose(T_base_hand @ a.T_hand_body)
                    p.resetBasePositionAndOrientation(a.body, pos, quat, physicsClientId=c)
            for label, a in attachments:
                if a is None:
                    continue
                if not (label == "held" and TABLE in ignore) and \
                        p.getClosestPoints(a.body, self.table, a.table_clearance_m, physicsClientId=c):
                    found.append(f"{label}:table")
                for name, body in obstacles.items():
                    if p.getClosestPoints(a.body, body, a.clearance_m, physicsClientId=c):
                        found.append(f"{label}:{name}")
                if label == "held" and any(pt[4] not in a.ignore_links for pt in p.getClosestPoints(a.body, r, 0.0, physicsClientId=c)):
                    found.append(f"{label}:arm")
                if found and first_only:
                    return found
        return found

    def path_is_free(self, path: np.ndarray, ignore: Sequence[str] = ()) -> bool:
        """True when every state of ``path`` (T, 7) radians is free."""
        return all(self.is_free(q, ignore) for q in np.asarray(path))


# -- planning ------------------------------------------------------------------------------

@dataclass(frozen=True)
class PlannerSettings:
    """How :class:`MotionPlanner` plans and times its paths.

    Attributes:
        algorithm: ``"rrtconnect"`` (default; see the module docstring for why) or ``"rrtstar"``.
        time_limit_s: planning time budget per attempt, seconds. RRTConnect stops at its first
            solution; RRT* keeps improving until the budget is spent.
        rrtstar_time_s: the budget RRT* spends per attempt (it always spends all of it), seconds.
        attempts: planning attempts before giving up (each a fresh tree).
        range_rad: RRTConnect's extension step in joint space, radians (0: OMPL's default,
            a fifth of the space's extent, about 2.7 rad for the Panda; 0.3 rad measured faster,
            with shorter paths).
        rrtstar_range_rad: RRT*'s extension step, radians. RRT* checks the motion to every
            rewiring neighbour, so long steps cost it dearly: at OMPL's default it found a
            first solution in 1 s on a third of free-space problems, at 0.3 rad on all.
        check_step_rad: joint-space resolution of motion checks, radians (an 0.02 rad step moves
            the hand by at most about 2 cm).
        shortcut: shorten a solution with OMPL's rope shortcutting and vertex reduction (measured:
            5–11 rad raw paths become 2–3 rad in 0.06–0.3 s).
        smooth: then smooth it with B-splines (another 5–10 % shorter, about 0.4 s more).
        try_direct: first check the straight joint-space segment and use it when it is free.
        joint_margin_rad: keep planned states this far inside the joint limits, radians.
        joint_speed_rad_s: peak joint speed of the timed trajectory, rad/s (the Panda's limits
            are 2.175–2.61 rad/s).
        joint_accel_rad_s2: acceleration of the trapezoidal speed profile, rad/s².
        dt_s: seconds between two way points of the timed trajectory.
    """

    algorithm: str = "rrtconnect"
    time_limit_s: float = 5.0
    rrtstar_time_s: float = 1.0
    attempts: int = 2
    range_rad: float = 0.3
    rrtstar_range_rad: float = 0.3
    check_step_rad: float = 0.02
    shortcut: bool = True
    smooth: bool = False
    try_direct: bool = True
    joint_margin_rad: float = 0.005
    joint_speed_rad_s: float = 0.6
    joint_accel_rad_s2: float = 1.5
    dt_s: float = 0.05

    def __post_init__(self) -> None:
        if self.algorithm not in PLANNERS:
            raise ValueError(f"unknown planner {self.algorithm!r}; use one of {', '.join(PLANNERS)}")


@dataclass
class PlanResult:
    """A planned motion.

    Attributes:
        path: (T, 7) radians, way points ``dt`` seconds apart from ``q_start`` to ``q_goal``,
            every one checked free; None when planning failed.
        dt: seconds between way points (pass it to ``Robot.execute_trajectory``).
        time_s: wall time spent planning (including simplification and timing), seconds.
        reason: ``"ok"`` or why there is no path (one of :data:`REASONS`).
        waypoints: (K, 7) the simplified geometric path before timing, radians.
        length_rad: joint-space length of ``waypoints`` (Euclidean in radians).
        raw_length_rad: length of the planner's path before simplification.
        planner: which planner found it (``"direct"`` when the straight segment was free).
    """

    path: np.ndarray | None
    dt: float
    time_s: float
    reason: str
    waypoints: np.ndarray | None = None
    length_rad: float = float("nan")
    raw_length_rad: float = float("nan")
    planner: str = ""

    @property
    def ok(self) -> bool:
        return self.reason == "ok"


class MotionPlanner:
    """Joint-space planning with OMPL between two arm configurations, collision checks by a :class:`CollisionScene`.

    Args:
        scene: the collision model (its objects, attachments and finger opening at planning time).
        limits: (lower, upper) joint limits, each (7,) radians (``Robot.joint_limits``).
        settings: planner, budgets and trajectory timing.
    """

    def __init__(self, scene: CollisionScene, limits: tuple[np.ndarray, np.ndarray],
                 settings: PlannerSettings = PlannerSettings()):
        self.scene = scene
        self.settings = settings
        lo, hi = (np.asarray(x, dtype=np.float64) for x in limits)
        self.lower = lo + settings.joint_margin_rad
        self.upper = hi - settings.joint_margin_rad
        # OMPL logs every solve at INFO level (its log level is process-wide)
        ou.setLogLevel(ou.LOG_WARN)

    def plan(self, q_start: Sequence[float], q_goal: Sequence[float], ignore: Sequence[str] = (),
             settings: PlannerSettings | None = None) -> PlanResult:
        """A collision-free timed path from ``q_start`` to ``q_goal`` (7,) radians.

        ``ignore`` names estimated objects the whole path may touch. The start may lie up to
        the joint margin outside the planning bounds (measured joints carry noise); it is
        clipped into them.
        """
        s = settings or self.settings
        t0 = time.perf_counter()
        q0 = np.clip(np.asarray(q_start, dtype=np.float64), self.lower, self.upper)
        q1 = np.clip(np.asarray(q_goal, dtype=np.float64), self.lower, self.upper)
        ignore = tuple(ignore)
        if not self.scene.is_free(q0, ignore):
            return PlanResult(None, s.dt_s, time.perf_counter() - t0, "start in collision")
        if not self.scene.is_free(q1, ignore):
            return PlanResult(None, s.dt_s, time.perf_counter() - t0, "goal in collision")
        if s.try_direct and self.scene.path_is_free(densify(np.stack([q0, q1]), s.check_step_rad), ignore):
            return self._finish(np.stack([q0, q1]), np.stack([q0, q1]), "direct", s, t0, ignore)
        for _ in range(max(1, s.attempts)):
            raw, smooth = self._solve(q0, q1, ignore, s)
            if smooth is None:
                continue
            result = self._finish(raw, smooth, s.algorithm, s, t0, ignore)
            if result.ok:
                return result
        return PlanResult(None, s.dt_s, time.perf_counter() - t0, "no plan")

    def _solve(self, q0: np.ndarray, q1: np.ndarray, ignore: tuple[str, ...], s: PlannerSettings):
        space = ob.RealVectorStateSpace(7)
        bounds = ob.RealVectorBounds(7)
        for i in range(7):
            bounds.setLow(i, float(self.lower[i]))
            bounds.setHigh(i, float(self.upper[i]))
        space.setBounds(bounds)
        setup = og.SimpleSetup(space)
        scene = self.scene
        setup.setStateValidityChecker(lambda state: scene.is_free([state[i] for i in range(7)], ignore))
        info = setup.getSpaceInformation()
        info.setStateValidityCheckingResolution(s.check_step_rad / space.getMaximumExtent())
        start, goal = space.allocState(), space.allocState()
        for i in range(7):
            start[i], goal[i] = float(q0[i]), float(q1[i])
        setup.setStartAndGoalStates(start, goal)
        if s.algorithm == "rrtstar":
            planner = og.RRTstar(info)
            setup.setOptimizationObjective(ob.PathLengthOptimizationObjective(info))
            budget, step = s.rrtstar_time_s, s.rrtstar_range_rad
        else:
            planner = og.RRTConnect(info)
            budget, step = s.time_limit_s, s.range_rad
        if step > 0:
            planner.setRange(step)
        setup.setPlanner(planner)
        setup.solve(budget)
        if not setup.haveExactSolutionPath():
            return None, None
        path = setup.getSolutionPath()
        raw = _states(path)
        if s.shortcut:
            simplifier = og.PathSimplifier(info)
            simplifier.ropeShortcutPath(path)
            simplifier.reduceVertices(path)
            if s.smooth:
                simplifier.smoothBSpline(path)
        return raw, _states(path)

    def _finish(self, raw: np.ndarray, waypoints: np.ndarray, planner: str, s: PlannerSettings, t0: float,
                ignore: tuple[str, ...]) -> PlanResult:
        path = time_parametrize(waypoints, s.dt_s, s.joint_speed_rad_s, s.joint_accel_rad_s2)
        # the timed path is checked state by state, with the segments between its states at the check step
        if not self.scene.path_is_free(densify(np.vstack([waypoints[:1], path]), s.check_step_rad), ignore):
            return PlanResult(None, s.dt_s, time.perf_counter() - t0, "no plan")
        return PlanResult(path, s.dt_s, time.perf_counter() - t0, "ok", waypoints=waypoints,
                          length_rad=path_length(waypoints), raw_length_rad=path_length(raw), planner=planner)


def _states(path) -> np.ndarray:
    return np.array([[path.getState(k)[i] for i in range(7)] for k in range(path.getStateCount())])


def _pose(T: np.ndarray) -> tuple[list[float], list[float]]:
    T = np.asarray(T, dtype=np.float64)
    return T[:3, 3].tolist(), matrix_to_quaternion(T[:3, :3]).tolist()


# -- paths as arrays -----------------------------------------------------------------------

def path_length(path: np.ndarray) -> float:
    """Euclidean joint-space length of a path (T, 7), radians."""
    path = np.asarray(path, dtype=np.float64)
    return float(np.linalg.norm(np.diff(path, axis=0), axis=1).sum()) if len(path) > 1 else 0.0


def densify(path: np.ndarray, step_rad: float) -> np.ndarray:
    """Insert states into ``path`` (T, 7) so that no joint moves more than ``step_rad`` between two; keeps the originals."""
    path = np.asarray(path, dtype=np.float64)
    out = [path[:1]]
    for a, b in zip(path[:-1], path[1:]):
        n = max(1, int(np.ceil(np.max(np.abs(b - a)) / step_rad)))
        s = np.arange(1, n + 1)[:, None] / n
        out.append(a + s * (b - a))
    return np.vstack(out)


def time_parametrize(path: np.ndarray, dt_s: float, speed_rad_s: float, accel_rad_s2: float) -> np.ndarray:
    """Way points (N, 7) every ``dt_s`` seconds along the piecewise-linear ``path`` (T, 7) radians.

    The path parameter is its length in the max-joint norm (the largest joint change), driven by a
    trapezoidal profile: accelerate at ``accel_rad_s2``, cruise at ``speed_rad_s``, decelerate,
    so that no joint exceeds ``speed_rad_s``. The result ends exactly at ``path[-1]`` and omits
    ``path[0]`` (where the robot already is).
    """
    path = np.asarray(path, dtype=np.float64)
    seg = np.max(np.abs(np.diff(path, axis=0)), axis=1) if len(path) > 1 else np.zeros(0)
    cum = np.concatenate([[0.0], np.cumsum(seg)])
    total = float(cum[-1])
    if total <= 1e-12:
        return path[-1:].copy()
    v, a = speed_rad_s, accel_rad_s2
    t_acc = v / a
    if a * t_acc**2 > total:  # triangular: never reaches cruise speed
        t_acc = np.sqrt(total / a)
        v = a * t_acc
    t_cruise = (total - a * t_acc**2) / v
    duration = 2 * t_acc + t_cruise
    n = max(1, int(np.ceil(duration / dt_s)))
    t = np.arange(1, n + 1) * dt_s
    # stretch time so the last way point lands at the end of the profile
    t = t * duration / t[-1]
    s = np.where(t < t_acc, 0.5 * a * t**2,
                 np.where(t < t_acc + t_cruise, 0.5 * a * t_acc**2 + v * (t - t_acc),
                          total - 0.5 * a * np.maximum(duration - t, 0.0) ** 2))
    s = np.clip(s, 0.0, total)
    k = np.clip(np.searchsorted(cum, s, side="right") - 1, 0, len(seg) - 1)
    frac = np.where(seg[k] > 0, (s - cum[k]) / np.where(seg[k] > 0, seg[k], 1.0), 1.0)
    out = path[k] + frac[:, None] * (path[k + 1] - path[k])
    out[-1] = path[-1]
    return out


def timed_line(q_from: np.ndarray, q_to: np.ndarray, settings: PlannerSettings) -> np.ndarray:
    """The straight joint-space segment from ``q_from`` to ``q_to`` (7,) as timed way points (N, 7)."""
    return time_parametrize(np.stack([q_from, q_to]), settings.dt_s, settings.joint_speed_rad_s, settings.joint_accel_rad_s2)


# -- Cartesian lines through the robot's own inverse kinematics -----------------------------

@dataclass(frozen=True)
class CartesianSettings:
    """Straight-line hand motions solved point by point with ``Robot.inverse_kinematics``.

    Attributes:
        step_m: distance between two solved way points along the line, metres.
        max_joint_jump_rad: largest joint change allowed between two solved way points; larger
            means the solver jumped to another arm configuration, and the line fails.
        speed_m_s: hand speed along the line, m/s (way points are timed by the joint-space profile).
    """

    step_m: float = 0.01
    max_joint_jump_rad: float = 0.25
    speed_m_s: float = 0.05


def cartesian_line(robot: Robot, T_from: np.ndarray, T_to: np.ndarray, q_start: np.ndarray,
                   settings: CartesianSettings = CartesianSettings(), frame: str = "grasp") -> np.ndarray | None:
    """Joint way points (N, 7) radians that move ``frame`` on a straight line from ``T_from`` to ``T_to`` (4, 4).

    Positions are interpolated linearly, rotations by the shortest rotation between the two
    (slerp). Each way point is solved from the previous one, starting at ``q_start`` (7,),
    which should put ``frame`` at ``T_from``. Returns None when a point is unreachable or the
    solution jumps by more than ``max_joint_jump_rad``. The first row is ``q_start``.
    """
    T_from, T_to = np.asarray(T_from, dtype=np.float64), np.asarray(T_to, dtype=np.float64)
    dist = float(np.linalg.norm(T_to[:3, 3] - T_from[:3, 3]))
    n = max(1, int(np.ceil(dist / settings.step_m)))
    slerp = Slerp([0.0, 1.0], Rotation.from_matrix(np.stack([T_from[:3, :3], T_to[:3, :3]])))
    qs = [np.asarray(q_start, dtype=np.float64)]
    for s in np.arange(1, n + 1) / n:
        T = make_transform(slerp([s]).as_matrix()[0], (1 - s) * T_from[:3, 3] + s * T_to[:3, 3])
        try:
            q = robot.inverse_kinematics(T, frame=frame, q_start=qs[-1])
        except Unreachable:  # this line cannot be followed
            return None
        if np.max(np.abs(q - qs[-1])) > settings.max_joint_jump_rad:
            return None
        qs.append(np.asarray(q, dtype=np.float64))
    return np.stack(qs)


def time_cartesian(path: np.ndarray, length_m: float, planner: PlannerSettings, cartesian: CartesianSettings) -> np.ndarray:
    """Timed way points (N, 7) for a Cartesian joint path (T, 7) of ``length_m`` metres at ``cartesian.speed_m_s``.

    Joint speed stays under ``planner.joint_speed_rad_s``; the hand's speed under ``speed_m_s``
    (the profile is slowed until both hold).
    """
    path = np.asarray(path, dtype=np.float64)
    joint_len = float(np.max(np.abs(np.diff(path, axis=0)), axis=1).sum()) if len(path) > 1 else 0.0
    # in the path parameter (max-joint radians), the hand's speed limit becomes a joint speed
    speed = planner.joint_speed_rad_s
    if length_m > 1e-9 and joint_len > 0:
        speed = min(speed, cartesian.speed_m_s * joint_len / length_m)
    return time_parametrize(path, planner.dt_s, speed, planner.joint_accel_rad_s2)
