"""The simulated Panda: position control through physics, and the robot's own (imperfect) kinematics.

Two models of the arm live here, on purpose:

- the *truth* is the Panda body in the physics scene, moved only by its joint
  motors (PyBullet position control, stepping physics at 240 Hz);
- the *belief* is what a real robot controller knows: the URDF kinematic chain
  (:class:`PandaKinematics`, pure numpy), joint readings with encoder noise and
  a fixed per-joint offset, and a hand-eye calibration with a small error.
  Forward kinematics of the camera uses the belief, so it drifts from the truth
  by the configured amounts, as on a real arm.

Inverse kinematics uses PyBullet's damped-least-squares solver with joint
limits, ranges and the ready pose as rest pose, on a kinematic copy of the arm
in a second PyBullet client (the robot's model of itself and its table), refined
by damped least squares on the URDF chain until the believed pose error is
within tolerance, and checked against the joint limits, the table and
hand-against-shoulder self-collision before the arm moves. Objects are not
checked: the robot does not know where they are (that is the pipeline's job).
"""

from __future__ import annotations

import math
import xml.etree.ElementTree as ET
from collections.abc import Sequence
from pathlib import Path

import numpy as np
import pybullet as p

from selfpose.geometry import invert, look_at, make_transform
from selfpose.interfaces import MotionResult, Robot
from selfpose.rotations import axis_angle, matrix_to_rotvec, rotation_angle, rpy_matrix
from selfpose.world.config import CameraConfig, RobotConfig, RobotImperfections, WorldConfig
from selfpose.world.errors import UnreachablePose, WorldError
from selfpose.world.scene import ARM_JOINTS, FINGER_JOINTS, GRASP_LINK, HAND_LINK, PANDA_URDF, Scene, matrix_to_pose

FRAMES = ("camera", "hand", "grasp")


def camera_mount(camera: CameraConfig) -> np.ndarray:
    """True ``T_hand_cam`` (4, 4) of the camera on ``panda_hand`` from its config."""
    return make_transform(rpy_matrix(camera.mount_rpy), np.asarray(camera.mount_translation, dtype=np.float64))


def pose_error(T_a: np.ndarray, T_b: np.ndarray) -> tuple[float, float]:
    """(translation metres, rotation radians) between two poses (4, 4)."""
    return float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])), float(rotation_angle(T_a[:3, :3], T_b[:3, :3]))


class PandaKinematics:
    """Forward kinematics of the Panda from its URDF, in numpy: ``T_base_link`` for arm joints q (7,).

    Frames: ``"hand"`` is ``panda_hand``; ``"grasp"`` is ``panda_grasptarget``
    (10.5 cm along the hand's z, between the fingertips). Both are URDF link
    frames, the ones PyBullet reports as ``worldLinkFramePosition/Orientation``.
    """

    def __init__(self, urdf: Path = PANDA_URDF):
        root = ET.parse(urdf).getroot()
        joints = {j.find("child").get("link"): j for j in root.findall("joint")}
        self._chains: dict[str, list[tuple[np.ndarray, np.ndarray | None]]] = {}
        self.lower = np.zeros(7)
        self.upper = np.zeros(7)
        self.max_velocity = np.zeros(7)
        for frame, link in (("hand", "panda_hand"), ("grasp", "panda_grasptarget")):
            chain = []
            name = link
            while name in joints:
                j = joints[name]
                origin = j.find("origin")
                xyz = [float(v) for v in origin.get("xyz", "0 0 0").split()]
                rpy = [float(v) for v in origin.get("rpy", "0 0 0").split()]
                T = make_transform(rpy_matrix(rpy), xyz)
                axis = None
                if j.get("type") == "revolute":
                    axis = np.array([float(v) for v in j.find("axis").get("xyz").split()])
                    k = int(j.get("name").removeprefix("panda_joint")) - 1
                    lim = j.find("limit")
                    self.lower[k], self.upper[k] = float(lim.get("lower")), float(lim.get("upper"))
                    self.max_velocity[k] = float(lim.get("velocity"))
                chain.append((T, axis))
                name = j.find("parent").get("link")
            self._chains[frame] = chain[::-1]

    def forward(self, q: Sequence[float], frame: str = "hand") -> np.ndarray:
        """``T_base_<frame>`` (4, 4) for arm joints ``q`` (7,) radians."""
        return self.forward_with_jacobian(q, frame)[0]

    def forward_with_jacobian(self, q: Sequence[float], frame: str = "hand") -> tuple[np.ndarray, np.ndarray]:
        """(``T_base_<frame>`` (4, 4), geometric Jacobian (6, 7)): rows are linear (m/rad) then angular velocity."""
        q = np.asarray(q, dtype=np.float64)
        T = np.eye(4)
        k = 0
        axes, origins = [], []
        for origin, axis in self._chains[frame]:
            T = T @ origin
            if axis is not None:
                axes.append(T[:3, :3] @ axis)
                origins.append(T[:3, 3].copy())
                T = T @ make_transform(axis_angle(axis, q[k]), np.zeros(3))
                k += 1
        z = np.array(axes)
        J = np.vstack([np.cross(z, T[:3, 3] - np.array(origins)).T, z.T])
        return T, J


class SimRobot(Robot):
    """The Panda in the PyBullet scene, behind the :class:`~selfpose.interfaces.Robot` interface."""

    def __init__(self, scene: Scene, config: WorldConfig):
        self._scene = scene
        self._cfg: RobotConfig = config.robot
        self._imp: RobotImperfections = config.imperfections
        self._dt = config.physics.time_step
        self._rng = config.rng("robot-encoders")
        self.kinematics = PandaKinematics()
        # fixed calibration errors, drawn once per world
        cal = config.rng("robot-calibration")
        self._joint_offset = cal.normal(0.0, 1.0, 7) * self._imp.joint_offset_rad
        bias_t = _unit(cal.normal(size=3)) * self._imp.hand_eye_translation_m
        bias_R = axis_angle(_unit(cal.normal(size=3)), self._imp.hand_eye_rotation_rad)
        # the calibrated hand-eye transform is off from the true mount by (bias_R, bias_t) in the camera frame
        self._T_hand_cam = camera_mount(config.camera) @ make_transform(bias_R, bias_t)
        self._stopped = False
        self._finger_target = 0.04
        self._finger_force = self._cfg.finger_force
        self._model = _KinematicModel(config)
        self._hold(self._scene.true_joint_positions())

    # -- state ---------------------------------------------------------------------------
    @property
    def T_hand_cam(self) -> np.ndarray:
        return self._T_hand_cam.copy()

    @property
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        return self.kinematics.lower.copy(), self.kinematics.upper.copy()

    def joint_positions(self) -> np.ndarray:
        q = self._scene.true_joint_positions() + self._joint_offset
        if self._imp.encoder_noise_rad > 0:
            q = q + self._rng.normal(0.0, self._imp.encoder_noise_rad, 7)
        return q

    def forward_kinematics(self, q: Sequence[float] | None = None, frame: str = "camera") -> np.ndarray:
        if frame not in FRAMES:
            raise WorldError(f"unknown robot frame {frame!r}; use one of {', '.join(FRAMES)}")
        q = self.joint_positions() if q is None else np.asarray(q, dtype=np.float64)
        if frame == "camera":
            return self.kinematics.forward(q, "hand") @ self._T_hand_cam
        return self.kinematics.forward(q, frame)

    # -- inverse kinematics ----------------------------------------------------------------
    def inverse_kinematics(self, T_base_target: np.ndarray, frame: str = "grasp",
                           q_start: Sequence[float] | None = None) -> np.ndarray:
        if frame not in FRAMES:
            raise WorldError(f"unknown robot frame {frame!r}; use one of {', '.join(FRAMES)}")
        T_base_target = np.asarray(T_base_target, dtype=np.float64)
        if T_base_target.shape != (4, 4) or not np.all(np.isfinite(T_base_target)):
            raise WorldError("inverse_kinematics needs a finite 4x4 pose")
        if frame == "camera":
            link_frame, T_link = "hand", T_base_target @ invert(self._T_hand_cam)
        else:
            link_frame, T_link = frame, T_base_target
        q0 = self.joint_positions() if q_start is None else np.asarray(q_start, dtype=np.float64)
        clearance = self._cfg.table_clearance + 0.02  # the camera housing is not in the URDF

        def camera_clear(q: np.ndarray) -> bool:
            return bool((self.kinematics.forward(q, "hand") @ self._T_hand_cam)[2, 3] > clearance)

        q, err = self._model.solve(self.kinematics, link_frame, T_link, q0, accept=camera_clear)
        if q is None:
            d = np.linalg.norm(T_base_target[:3, 3])
            raise UnreachablePose(
                f"no joint configuration puts the {frame} at {np.round(T_base_target[:3, 3], 3).tolist()} "
                f"({d:.2f} m from the base) within the joint limits and free of collisions with the table and itself "
                f"(best error {err[0] * 1000:.1f} mm, {math.degrees(err[1]):.1f} deg)")
        return q

    # -- motion --------------------------------------------------------------------------
    def move_to_joints(self, q: Sequence[float], speed: float = 1.0) -> MotionResult:
        q = self._check_joints(q)
        if not 0.0 < speed <= 1.0:
            raise WorldError(f"speed must be in (0, 1], got {speed}")
        q0 = self.joint_positions()
        v = self._cfg.joint_speed * speed
        # smoothstep profile: peak velocity is 1.5x the mean, so take 1.5x as long
        duration = max(0.1, 1.5 * float(np.max(np.abs(q - q0))) / v)
        n = max(1, int(round(duration / self._dt)))
        s = np.linspace(0, 1, n + 1)[1:]
        blend = 3 * s**2 - 2 * s**3
        dblend = (6 * s - 6 * s**2) / duration
        path = q0[None] + blend[:, None] * (q - q0)[None]
        vel = dblend[:, None] * (q - q0)[None]
        return self._follow(path, vel)

    def execute_trajectory(self, trajectory: np.ndarray, dt: float) -> MotionResult:
        traj = np.asarray(trajectory, dtype=np.float64)
        if traj.ndim != 2 or traj.shape[1] != 7 or len(traj) == 0:
            raise WorldError(f"a trajectory is (T, 7) joint way points, got shape {traj.shape}")
        if dt <= 0:
            raise WorldError(f"trajectory dt must be positive, got {dt}")
        for q in traj:
            self._check_joints(q)
        steps = max(1, int(round(dt / self._dt)))
        pts = np.vstack([self.joint_positions()[None], traj])
        speed = np.abs(np.diff(pts, axis=0)).max(axis=0) / dt
        if np.any(speed > self.kinematics.max_velocity):
            k = int(np.argmax(speed / self.kinematics.max_velocity))
            raise WorldError(f"the trajectory moves joint {k + 1} at {speed[k]:.2f} rad/s, above its limit of "
                             f"{self.kinematics.max_velocity[k]:.2f} rad/s; give it more time (dt) or more way points")
        s = np.arange(1, steps + 1) / steps
        path = np.concatenate([a[None] + s[:, None] * (b - a)[None] for a, b in zip(pts[:-1], pts[1:])])
        vel = np.repeat((pts[1:] - pts[:-1]) / dt, steps, axis=0)
        return self._follow(path, vel)

    def stop(self) -> None:
        # commands block in simulation, so this acts between commands or from a callback during one
        self._stopped = True
        self._hold(self._scene.true_joint_positions())

    def move_camera_look_at(self, eye: Sequence[float], target: Sequence[float],
                            up: Sequence[float] = (0.0, 0.0, 1.0), speed: float = 1.0) -> MotionResult:
        try:
            T_base_cam = look_at(eye, target, up)
        except ValueError as e:
            raise WorldError(str(e)) from e
        q = self.inverse_kinematics(T_base_cam, frame="camera")
        return self.move_to_joints(q, speed=speed)

    def move_to_ready(self) -> MotionResult:
        return self.move_to_joints(np.asarray(self._cfg.start_joints))

    # -- gripper -------------------------------------------------------------------------
    def gripper_open(self) -> None:
        self._move_fingers(0.04, self._cfg.finger_force)

    def gripper_close(self, force: float | None = None) -> float:
        force = self._cfg.finger_force if force is None else float(force)
        if force <= 0:
            raise WorldError(f"grasp force must be positive, got {force}")
        self._move_fingers(0.0, force)
        return self.gripper_width()

    def gripper_width(self) -> float:
        return float(self._scene.finger_positions().sum())

    # -- internals -----------------------------------------------------------------------
    def _check_joints(self, q: Sequence[float]) -> np.ndarray:
        q = np.asarray(q, dtype=np.float64).reshape(-1)
        if q.shape != (7,) or not np.all(np.isfinite(q)):
            raise WorldError(f"joint targets are 7 finite angles in radians, got {q.tolist()}")
        lo, hi = self.joint_limits
        bad = np.nonzero((q < lo - 1e-9) | (q > hi + 1e-9))[0]
        if len(bad):
            k = int(bad[0])
            raise WorldError(f"joint {k + 1} target {q[k]:.3f} rad is outside its limits [{lo[k]:.3f}, {hi[k]:.3f}]")
        return q

    def _command(self, q_true: np.ndarray, qd: np.ndarray | None = None) -> None:
        c = self._scene.client
        kw = {}
        if qd is not None:
            kw["targetVelocities"] = list(qd)
        p.setJointMotorControlArray(
            self._scene.robot, ARM_JOINTS, p.POSITION_CONTROL, targetPositions=list(q_true),
            forces=list(self._cfg.arm_forces), positionGains=[self._cfg.position_gain] * 7,
            velocityGains=[self._cfg.velocity_gain] * 7, physicsClientId=c, **kw)
        p.setJointMotorControlArray(
            self._scene.robot, FINGER_JOINTS, p.POSITION_CONTROL, targetPositions=[self._finger_target] * 2,
            forces=[self._finger_force] * 2, physicsClientId=c)

    def _hold(self, q_true: np.ndarray) -> None:
        self._target_true = np.asarray(q_true, dtype=np.float64)
        self._command(self._target_true)

    def _follow(self, path: np.ndarray, vel: np.ndarray) -> MotionResult:
        """Track a (N, 7) path in measured-joint coordinates, one point per physics step, then settle."""
        self._stopped = False
        start = self._scene.time
        for q, qd in zip(path, vel):
            if self._stopped:
                break
            self._target_true = q - self._joint_offset
            self._command(self._target_true, qd)
            self._scene.step()
        stopped = self._stopped
        if not stopped:
            self._command(self._target_true)
            limit = int(self._cfg.settle_timeout / self._dt)
            for _ in range(limit):
                err = np.max(np.abs(self._scene.true_joint_positions() - self._target_true))
                if err < self._cfg.settle_tolerance and np.max(np.abs(self._scene.true_joint_velocities())) < 0.01:
                    break
                self._scene.step()
        target = self._target_true + self._joint_offset
        final = float(np.max(np.abs(self.joint_positions() - target)))
        reached = not stopped and float(np.max(np.abs(self._scene.true_joint_positions() - self._target_true))) \
            < self._cfg.settle_tolerance
        return MotionResult(reached=reached, final_error=final, duration=self._scene.time - start, stopped=stopped)

    def _move_fingers(self, target: float, force: float) -> None:
        self._finger_target, self._finger_force = target, force
        self._command(self._target_true)
        dist = abs(self.gripper_width() / 2 - target)
        max_steps = int((dist / self._cfg.gripper_speed + 1.0) / self._dt)
        still = 0
        prev = self._scene.finger_positions()
        for _ in range(max_steps):
            self._scene.step()
            now = self._scene.finger_positions()
            still = still + 1 if np.max(np.abs(now - prev)) < 2e-6 else 0
            prev = now
            if still >= 12 or np.max(np.abs(now - target)) < 1e-4:
                break


def _unit(v: np.ndarray) -> np.ndarray:
    n = np.linalg.norm(v)
    return v / n if n > 0 else np.array([1.0, 0.0, 0.0])


class _KinematicModel:
    """The robot's model of itself and its table: a kinematic Panda in a second PyBullet client.

    Used for inverse kinematics and for checking a solution against the table;
    it never steps physics and never sees the objects.
    """

    def __init__(self, config: WorldConfig):
        self.cfg = config.robot
        self.client = p.connect(p.DIRECT)
        c = self.client
        self.robot = p.loadURDF(str(PANDA_URDF), useFixedBase=True, physicsClientId=c)
        t = config.table
        half = [t.size[0] / 2, t.size[1] / 2, t.thickness / 2]
        col = p.createCollisionShape(p.GEOM_BOX, halfExtents=half, physicsClientId=c)
        self.table = p.createMultiBody(0, col, -1, basePosition=(t.x_min + t.size[0] / 2, 0, -t.thickness / 2),
                                       physicsClientId=c)
        n = p.getNumJoints(self.robot, physicsClientId=c)
        self.movable = [j for j in range(n) if p.getJointInfo(self.robot, j, physicsClientId=c)[2] != p.JOINT_FIXED]
        info = [p.getJointInfo(self.robot, j, physicsClientId=c) for j in self.movable]
        self.lower = [i[8] for i in info]
        self.upper = [i[9] for i in info]
        self.ranges = [u - lo for lo, u in zip(self.lower, self.upper)]
        self.rest = list(config.robot.start_joints) + [0.04, 0.04]
        self.rng = np.random.default_rng(0)

    def close(self) -> None:
        if self.client is not None and p.isConnected(self.client):
            p.disconnect(self.client)
        self.client = None

    def __del__(self):  # pragma: no cover - best effort at interpreter exit
        try:
            self.close()
        except Exception:
            pass

    def _set(self, q: np.ndarray) -> None:
        for j, v in zip(ARM_JOINTS, q):
            p.resetJointState(self.robot, j, float(v), physicsClientId=self.client)
        for j in FINGER_JOINTS:
            p.resetJointState(self.robot, j, 0.04, physicsClientId=self.client)

    #: link pairs (PyBullet indices; −1 is the base plate) that must not touch: the hand and
    #: fingers against the shoulder, the wrist against the base. Neighbours always touch.
    SELF_COLLISION_PAIRS = [(a, b) for a in (8, 9, 10) for b in (-1, 0, 1, 2)] + [(5, -1), (5, 0), (6, -1), (6, 0)]

    def _collision_free(self, q: np.ndarray) -> bool:
        """No link within ``table_clearance`` of the table, and no hand-shoulder self-collision."""
        self._set(q)
        c = self.client
        pts = p.getClosestPoints(self.robot, self.table, self.cfg.table_clearance, physicsClientId=c)
        # the base plate (PyBullet link -1) stands on the table
        if any(pt[3] >= 0 for pt in pts):
            return False
        for a, b in self.SELF_COLLISION_PAIRS:
            if p.getClosestPoints(self.robot, self.robot, 0.0, linkIndexA=a, linkIndexB=b, physicsClientId=c):
                return False
        return True

    def solve(self, kin: PandaKinematics, frame: str, T_target: np.ndarray, q0: np.ndarray, accept=None):
        """Joints (7,) reaching ``T_target`` for ``frame``, or (None, best (metres, radians) error).

        Each attempt seeds PyBullet's null-space IK (limits, ranges, rest pose) from
        a start configuration, then refines with damped least squares on the URDF
        chain, pulling towards the rest pose in the null space and clamping to the
        limits. Attempts start from the current joints, the rest pose, then random
        perturbations of it.
        """
        link = HAND_LINK if frame == "hand" else GRASP_LINK
        pos, quat = matrix_to_pose(T_target)
        lo, hi = kin.lower, kin.upper
        rest = np.asarray(self.cfg.start_joints)
        best = (np.inf, np.inf)
        starts = [np.clip(q0, lo, hi), rest]
        rng = np.random.default_rng(0)  # deterministic: the same request gives the same answer
        starts += [np.clip(rest + rng.normal(0, 0.6, 7), lo, hi) for _ in range(self.cfg.ik_restarts)]
        for start in starts:
            self._set(start)
            sol = p.calculateInverseKinematics(
                self.robot, link, pos, quat, lowerLimits=self.lower, upperLimits=self.upper,
                jointRanges=self.ranges, restPoses=[*start, 0.04, 0.04], maxNumIterations=100,
                residualThreshold=1e-5, physicsClientId=self.client)
            q = _dls_refine(kin, frame, T_target, np.clip(np.asarray(sol[:7]), lo, hi), rest,
                            self.cfg.ik_iterations)
            err = pose_error(kin.forward(q, frame), T_target)
            if err[0] + 0.1 * err[1] < best[0] + 0.1 * best[1]:
                best = err
            if err[0] < self.cfg.ik_position_tolerance and err[1] < self.cfg.ik_rotation_tolerance \
                    and self._collision_free(q) and (accept is None or accept(q)):
                return q, err
        return None, best


def _dls_refine(kin: PandaKinematics, frame: str, T_target: np.ndarray, q: np.ndarray, rest: np.ndarray,
                iterations: int, damping: float = 0.02, null_gain: float = 0.05) -> np.ndarray:
    """Damped-least-squares IK iterations from ``q`` (7,) towards ``T_target``; stays within the joint limits."""
    lo, hi = kin.lower, kin.upper
    for _ in range(iterations):
        T, J = kin.forward_with_jacobian(q, frame)
        e = np.concatenate([T_target[:3, 3] - T[:3, 3],
                            matrix_to_rotvec(T_target[:3, :3] @ T[:3, :3].T)])
        if np.linalg.norm(e[:3]) < 1e-6 and np.linalg.norm(e[3:]) < 1e-5:
            break
        JJt = J @ J.T + damping**2 * np.eye(6)
        dq = J.T @ np.linalg.solve(JJt, e)
        J_pinv = J.T @ np.linalg.inv(J @ J.T + 1e-6 * np.eye(6))
        dq += (np.eye(7) - J_pinv @ J) @ (null_gain * (rest - q))
        step = np.max(np.abs(dq))
        if step > 0.3:
            dq *= 0.3 / step
        q = np.clip(q + dq, lo, hi)
    return q
