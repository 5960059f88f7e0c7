"""What the pipeline may know of the world: the interfaces a real Panda with a RealSense implements too.

The pipeline (perception, estimation, interaction, collect, data, train) talks
to the world only through these classes. The simulated cell in
:mod:`selfpose.world` implements them; a driver for a real robot would
implement the same ones with libfranka and librealsense. Nothing here imports a
simulator, and nothing here carries ground truth: true object poses and true
masks live in the world's oracle, which only evaluation, tests and benchmarks
receive.

Frames and units (see :mod:`selfpose.geometry`):

- ``base``: the robot base frame (``panda_link0``), x forward over the table,
  z up, metres. All robot-side poses are given in it.
- ``cam``: the camera's optical frame, OpenCV convention (x right, y down,
  z along the viewing direction), at the colour sensor's centre of projection.
- ``T_a_b`` is a 4×4 transform that maps points in frame b to frame a.
- Joint angles in radians, widths and distances in metres, times in seconds.
"""

from __future__ import annotations

from abc import ABC, abstractmethod
from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np


class CommandRefused(Exception):
    """A command the robot (or workspace) refused or could not finish; the arm holds still, the message says why in one line.

    Implementations raise this or a subclass (the simulated world's ``WorldError`` is one).
    """


class Unreachable(Exception):
    """No joint configuration within the limits puts the requested frame at the requested pose.

    :meth:`Robot.inverse_kinematics` (and every command built on it) raises this, or a
    subclass, before the arm moves.
    """


#: The Panda's ready pose (radians): elbow up, hand pointing down over the table.
READY_JOINTS = (0.0, -np.pi / 4, 0.0, -3 * np.pi / 4, 0.0, np.pi / 2, np.pi / 4)


@dataclass(frozen=True, eq=False)
class Frame:
    """One RGB-D capture, with what the robot believed about where the camera was.

    Attributes:
        rgb: (H, W, 3) uint8, sRGB colour image.
        depth: (H, W) float32, metric z along the optical axis in metres, registered
            to the colour image (pixel (v, u) of both shows the same ray); 0 = no measurement.
        K: (3, 3) float64 pinhole intrinsics in pixels; pixel (0, 0) is the centre of
            the top-left pixel (OpenCV).
        T_base_cam: (4, 4) camera pose in the robot base frame from forward kinematics
            of the measured joints and the calibrated hand-eye transform. This is the
            robot's belief, not the truth: it carries encoder noise and calibration error.
        timestamp: seconds on the robot's clock when the image was exposed.
        joint_positions: (7,) measured arm joints (radians) that ``T_base_cam`` was computed from.
        frame_id: sequence number of the capture on this camera, increasing from 0.
    """

    rgb: np.ndarray
    depth: np.ndarray
    K: np.ndarray
    T_base_cam: np.ndarray
    timestamp: float
    joint_positions: np.ndarray = field(default_factory=lambda: np.zeros(7))
    frame_id: int = 0

    def __post_init__(self) -> None:
        rgb = np.asarray(self.rgb)
        depth = np.asarray(self.depth)
        if rgb.dtype != np.uint8 or rgb.ndim != 3 or rgb.shape[2] != 3:
            raise ValueError(f"Frame.rgb must be (H, W, 3) uint8, got {rgb.dtype} {rgb.shape}")
        if depth.dtype != np.float32 or depth.shape != rgb.shape[:2]:
            raise ValueError(f"Frame.depth must be (H, W) float32 matching rgb, got {depth.dtype} {depth.shape}")
        if np.shape(self.K) != (3, 3) or np.shape(self.T_base_cam) != (4, 4):
            raise ValueError("Frame.K must be (3, 3) and Frame.T_base_cam (4, 4)")

    @property
    def height(self) -> int:
        return int(self.rgb.shape[0])

    @property
    def width(self) -> int:
        return int(self.rgb.shape[1])


@dataclass(frozen=True)
class MotionResult:
    """How a commanded motion ended.

    Attributes:
        reached: True when the arm settled within tolerance of the final target.
        final_error: largest absolute joint error at the end, radians (from measured joints).
        duration: seconds the motion took on the robot's clock.
        stopped: True when the motion was cut short (by :meth:`Robot.stop` or a safety reflex).
    """

    reached: bool
    final_error: float
    duration: float
    stopped: bool = False


class Camera(ABC):
    """An RGB-D camera on the robot's hand (RealSense D415-like)."""

    @property
    @abstractmethod
    def K(self) -> np.ndarray:
        """(3, 3) intrinsics of the images :meth:`capture` returns, pixels."""

    @property
    @abstractmethod
    def resolution(self) -> tuple[int, int]:
        """(width, height) of captured images, pixels."""

    @abstractmethod
    def capture(self) -> Frame:
        """Expose one RGB-D frame now and return it with the forward-kinematics camera pose."""


class Robot(ABC):
    """A 7-DoF arm with a parallel-jaw gripper and a camera on the hand.

    Joint vectors are (7,) float64 radians in the arm's joint order. Every command
    blocks until the motion has ended (or was stopped) and returns a
    :class:`MotionResult`. Targets that cannot be reached raise an error before
    the arm moves.
    """

    #: Number of arm joints.
    dof: int = 7

    @property
    @abstractmethod
    def joint_limits(self) -> tuple[np.ndarray, np.ndarray]:
        """(lower, upper), each (7,) radians."""

    @property
    @abstractmethod
    def T_hand_cam(self) -> np.ndarray:
        """(4, 4) calibrated hand-eye transform: the camera's optical frame in the hand frame (a belief)."""

    @abstractmethod
    def joint_positions(self) -> np.ndarray:
        """(7,) measured joint angles in radians (encoder readings, with their noise)."""

    @abstractmethod
    def move_to_joints(self, q: Sequence[float], speed: float = 1.0) -> MotionResult:
        """Move to joint angles ``q`` (7,) radians along a straight line in joint space.

        ``speed`` scales the robot's default joint velocity (0 < speed ≤ 1).
        """

    @abstractmethod
    def execute_trajectory(self, trajectory: np.ndarray, dt: float) -> MotionResult:
        """Follow joint way points ``trajectory`` (T, 7) radians, one every ``dt`` seconds."""

    @abstractmethod
    def stop(self) -> None:
        """Stop now and hold the current position (a motion in progress ends with ``stopped=True``)."""

    @abstractmethod
    def forward_kinematics(self, q: Sequence[float] | None = None, frame: str = "camera") -> np.ndarray:
        """Pose ``T_base_<frame>`` (4, 4) for joints ``q`` (default: the measured joints).

        ``frame`` is ``"camera"`` (optical frame, through the calibrated hand-eye
        transform), ``"hand"`` (the flange-mounted hand) or ``"grasp"`` (the point
        between the fingertips where a grasp closes; z is the approach axis).
        """

    @abstractmethod
    def inverse_kinematics(self, T_base_target: np.ndarray, frame: str = "grasp",
                           q_start: Sequence[float] | None = None) -> np.ndarray:
        """Joint angles (7,) that put ``frame`` at ``T_base_target`` (4, 4), within the joint limits.

        Raises :class:`Unreachable` (the world's ``UnreachablePose`` is one) if no such solution exists.
        """

    @abstractmethod
    def move_camera_look_at(self, eye: Sequence[float], target: Sequence[float],
                            up: Sequence[float] = (0.0, 0.0, 1.0), speed: float = 1.0) -> MotionResult:
        """Move the camera to ``eye`` (3,) looking at ``target`` (3,), both in the base frame, metres.

        ``up`` is the base-frame direction that should appear upwards in the image.
        Solved through inverse kinematics of the camera frame.
        """

    @abstractmethod
    def gripper_open(self) -> None:
        """Open the gripper fully."""

    @abstractmethod
    def gripper_close(self, force: float | None = None) -> float:
        """Close the gripper with ``force`` newtons (default: the robot's grasp force); returns the width in metres."""

    @abstractmethod
    def gripper_width(self) -> float:
        """Distance between the fingers, metres (0 when closed on nothing)."""


class Workspace(ABC):
    """What a human does for the robot: put objects out on the table, shuffle them, take them away.

    The workspace says which objects it put out (by catalog name), as a person
    would, but never where: finding that is the pipeline's job.
    """

    @abstractmethod
    def present(self, names: Sequence[str] | None = None, count: int | None = None,
                seed: int | None = None) -> list[str]:
        """Put objects on the table in clutter and return their catalog names.

        Either ``names`` (the objects to put out) or ``count`` (that many objects
        chosen at random from the catalog). Objects already on the table stay.
        """

    @abstractmethod
    def rearrange(self, seed: int | None = None) -> None:
        """Pick every object up and put it down again somewhere else on the table."""

    @abstractmethod
    def clear(self) -> None:
        """Take every object off the table."""

    @abstractmethod
    def names(self) -> list[str]:
        """Catalog names of the objects on the table now (one entry per object)."""

    @property
    @abstractmethod
    def centre(self) -> np.ndarray:
        """(3,) centre of the area where objects are put out, base frame, metres (on the table top)."""

    @property
    @abstractmethod
    def half_extent(self) -> np.ndarray:
        """(2,) x, y half sizes of that area, metres: the one definition of where the table's objects are.

        The system's own regions follow from it (what stands on the table, where the
        scene's change is judged, where a grasped object is put down), each with its margin.
        """
