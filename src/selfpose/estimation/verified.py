"""What the robot knows of a static scene: each object's latest verified pose in the base frame, and checking it in a new frame.

Between two interactions nothing on the table moves, so a pose the gate passed
in one frame, kept in the base frame, holds in every later frame: forward
kinematics brings it into the new camera. The collection loop keeps these for
the interaction it plans, the grasping trials re-check them before initializing
anything again, and scene fusion replaces them by the fused poses.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping, Sequence

import numpy as np

from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.initialization import ObjectPose, PoseInitializer
from selfpose.geometry import invert


class VerifiedPoses:
    """name → the latest verified ``T_base_obj`` (4, 4) metres of a static scene."""

    def __init__(self) -> None:
        self.poses: dict[str, np.ndarray] = {}

    def clear(self) -> None:
        self.poses = {}

    def keep_only(self, names: Iterable[str]) -> None:
        """Forget every object not in ``names`` (taken off the table)."""
        keep = set(names)
        self.poses = {n: T for n, T in self.poses.items() if n in keep}

    def remember(self, poses: Iterable[ObjectPose], T_base_cam: np.ndarray) -> list[str]:
        """Keep the accepted ones of ``poses`` (each ``T_cam_obj`` in a camera at ``T_base_cam`` (4, 4)); returns the names that failed."""
        failed = []
        for p in poses:
            if p.accepted and p.T_cam_obj is not None:
                self.poses[p.name] = np.asarray(T_base_cam, dtype=np.float64) @ p.T_cam_obj
            else:
                failed.append(p.name)
        return failed

    def set(self, name: str, T_base_obj: np.ndarray) -> None:
        self.poses[name] = np.asarray(T_base_obj, dtype=np.float64)

    def get(self, name: str) -> np.ndarray | None:
        return self.poses.get(name)

    def in_camera(self, T_base_cam: np.ndarray, names: Sequence[str] | None = None) -> dict[str, np.ndarray]:
        """name → ``T_cam_obj`` (4, 4) in a camera at ``T_base_cam``, for the known ones of ``names`` (default: all)."""
        T_cam_base = invert(np.asarray(T_base_cam, dtype=np.float64))
        return {n: T_cam_base @ T for n, T in self.poses.items() if names is None or n in names}


def reverify(initializer: PoseInitializer, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, poses: Mapping[str, np.ndarray]) -> dict[str, ObjectPose]:
    """Refine and gate known poses (name → ``T_cam_obj`` (4, 4) in this frame's camera) on a frame, all rendered together.

    Returns name → :class:`ObjectPose` with its verdict (method ``"re-evaluation"``).
    """
    names = list(poses)
    if not names:
        return {}
    _, masks = initializer.segment(rgb, depth, names, K=K)
    results = {n: ObjectPose(n, np.asarray(T, dtype=np.float64), Verdict.failed("not evaluated"), method="re-evaluation") for n, T in poses.items()}
    initializer.verifier.verify(names, results, rgb, depth, K, masks)
    return results
