"""Camera way points around a scene: look-at poses on a ring, for touring and for pose tracking.

Pure geometry from robot-side knowledge only (where the workspace is, how far
and how high the camera should be); no ground truth goes in. Frames follow
:mod:`selfpose.geometry`: the poses are ``T_base_cam`` of an OpenCV camera,
metres and radians.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from selfpose.interfaces import Unreachable
from selfpose.viewsphere import LookAt, ring_waypoints

__all__ = ["DEFAULT_POLICY", "LookAt", "ReachableView", "ViewPolicy", "default_view", "reachable_views", "ring_waypoints"]


@dataclass(frozen=True)
class ViewPolicy:
    """How the wrist camera looks at the clutter: the one definition every tour, benchmark and collection run uses.

    The standard view is the paper's grasp-trial view (about 0.5 m, 55° elevation),
    from the robot's side (azimuth π about the workspace centre, measured from the
    base's +x). A tracking sweep runs rings at ``elevations_deg`` (the standard one
    and a spread above and below it) over the azimuths the Panda reaches at that
    distance (it cannot reach around to the far side of the table), one frame every
    ``frame_step_deg`` of azimuth, alternating direction from ring to ring.
    """

    distance_m: float = 0.5
    elevation_deg: float = 55.0
    azimuth_deg: float = 180.0  # the standard view: from the robot's side
    target_height_m: float = 0.05  # looked-at point above the workspace centre: about the middle of a tabletop object
    elevations_deg: tuple[float, ...] = (55.0, 70.0, 40.0)
    azimuth_range_deg: tuple[float, float] = (120.0, 240.0)
    frame_step_deg: float = 10.0

    def __post_init__(self) -> None:
        if self.distance_m <= 0 or self.frame_step_deg <= 0:
            raise ValueError("the view distance and the frame step must be positive")
        if not self.elevations_deg or not all(0 < e <= 90 for e in (*self.elevations_deg, self.elevation_deg)):
            raise ValueError(f"elevations must lie in (0, 90] degrees, got {self.elevations_deg}")
        if self.azimuth_range_deg[1] < self.azimuth_range_deg[0]:
            raise ValueError(f"azimuth range must be (start, end) with start <= end, got {self.azimuth_range_deg}")

    def target(self, workspace_centre: Sequence[float]) -> np.ndarray:
        """(3,) the point every view looks at, base frame, metres."""
        return np.asarray(workspace_centre, dtype=np.float64) + np.array([0.0, 0.0, self.target_height_m])

    def standard_view(self, workspace_centre: Sequence[float], azimuth_deg: float | None = None) -> LookAt:
        """The single standard view (the policy's elevation and distance; ``azimuth_deg`` default: the robot's side)."""
        a = np.radians(self.azimuth_deg if azimuth_deg is None else azimuth_deg)
        return ring_waypoints(self.target(workspace_centre), np.radians(self.elevation_deg), self.distance_m, 1, azimuth_range=(a, a))[0]

    def sweep(self, workspace_centre: Sequence[float]) -> list[LookAt]:
        """The tracking sweep: rings at every elevation, ``frame_step_deg`` apart, alternating direction (a serpentine).

        The first view of the first ring is the azimuth nearest the standard view, so a
        sweep starts where initialization looked (the first ring runs outwards from it
        to one end of the range, then back across the whole range on the next ring).
        """
        start, end = self.azimuth_range_deg
        n = max(1, int(round((end - start) / self.frame_step_deg)) + 1)
        azimuths = np.linspace(start, end, n)
        first = int(np.argmin(np.abs(azimuths - self.azimuth_deg)))
        target = self.target(workspace_centre)
        views: list[LookAt] = []
        for r, elevation in enumerate(self.elevations_deg):
            if r == 0:
                order = azimuths[first:]  # from the standard view to the end of the range
            else:
                order = azimuths[::-1] if r % 2 else azimuths
            for a in order:
                a = np.radians(a)
                views += ring_waypoints(target, np.radians(elevation), self.distance_m, 1, azimuth_range=(a, a))
        return views


@dataclass(frozen=True)
class ReachableView:
    """A way point the arm can take: the view and the joint angles (7,) radians that put the camera there."""

    view: LookAt
    joints: np.ndarray


def reachable_views(robot, views: Sequence[LookAt], q_start: Sequence[float] | None = None) -> tuple[list[ReachableView], list[LookAt]]:
    """Solve each view's inverse kinematics (from the previous solution, so the arm moves smoothly): (reachable, skipped).

    ``robot`` is the :class:`~selfpose.interfaces.Robot`; its IK checks joint limits,
    the table and self-collision, so a reachable view is also collision-free for the arm
    (the camera stays ``distance_m`` from the clutter). An unreachable view is skipped.
    """
    reachable, skipped = [], []
    q = None if q_start is None else np.asarray(q_start, dtype=np.float64)
    for v in views:
        solution = None
        for start in (q, None) if q is not None else (None,):  # from the previous way point, else from where the arm is
            try:
                solution = robot.inverse_kinematics(v.pose, frame="camera", q_start=start)
                break
            except Unreachable:
                continue
        if solution is None:
            skipped.append(v)
            continue
        q = np.asarray(solution, dtype=np.float64)
        reachable.append(ReachableView(v, q))
    return reachable, skipped


DEFAULT_POLICY = ViewPolicy()
"""The standard viewing policy."""


def default_view(workspace_centre: Sequence[float], azimuth: float | None = None) -> LookAt:
    """The standard single view of the workspace (see :class:`ViewPolicy`); ``azimuth`` in radians, default the robot's side."""
    return DEFAULT_POLICY.standard_view(workspace_centre, None if azimuth is None else float(np.degrees(azimuth)))
