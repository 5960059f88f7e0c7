"""Errors of pose estimates against the simulated world's truth (evaluation only: the pipeline never imports this).

Estimates are matched to true instances by object name (the workspace names
each object once). For a name with several true instances the closest one
(by ADD-S) is taken.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import asdict, dataclass

import numpy as np

from selfpose.evaluate.pose_error import add, add_s, rotation_error
from selfpose.objects.model import ObjectModel

MODEL_POINTS = 1000
"""Model points ADD and ADD-S average over (the mesh's vertices, evenly subsampled)."""


@dataclass
class PoseErrors:
    """Errors of one estimate: ADD, ADD-S and translation in metres, rotation in degrees (symmetry-aware)."""

    add_m: float
    add_s_m: float
    rotation_deg: float
    translation_m: float

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def missing(cls) -> PoseErrors:
        inf = float("inf")
        return cls(inf, inf, 180.0, inf)


def model_points(model: ObjectModel, n: int = MODEL_POINTS) -> np.ndarray:
    """Up to ``n`` model vertices (N, 3) metres, evenly subsampled (deterministic)."""
    v = np.asarray(model.vertices, dtype=np.float64)
    return v if len(v) <= n else v[np.linspace(0, len(v) - 1, n).astype(np.int64)]


def pose_errors(T_est: np.ndarray | None, T_true: np.ndarray, model: ObjectModel) -> PoseErrors:
    """Errors of ``T_est`` (4, 4) against ``T_true`` (4, 4), both ``T_cam_obj`` in metres; ``missing`` when no estimate."""
    if T_est is None:
        return PoseErrors.missing()
    pts = model_points(model)
    R, t, Rg, tg = T_est[:3, :3], T_est[:3, 3], T_true[:3, :3], T_true[:3, 3]
    return PoseErrors(
        add_m=add(R, t, Rg, tg, pts),
        add_s_m=add_s(R, t, Rg, tg, pts),
        rotation_deg=float(np.degrees(rotation_error(R, Rg, model))),
        translation_m=float(np.linalg.norm(t - tg)),
    )


def match_truth(name: str, T_est: np.ndarray | None, truth_poses: Mapping[int, np.ndarray], truth_names: Mapping[int, str], model: ObjectModel) -> tuple[int | None, PoseErrors]:
    """(instance id, errors) of the true instance of ``name`` that ``T_est`` is closest to (None if the world has none)."""
    best: tuple[int | None, PoseErrors] = (None, PoseErrors.missing())
    for inst, n in truth_names.items():
        if n != name:
            continue
        e = pose_errors(T_est, truth_poses[inst], model)
        if best[0] is None or e.add_s_m < best[1].add_s_m:
            best = (inst, e)
    return best
