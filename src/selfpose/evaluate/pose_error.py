"""Pose errors as plain functions over numpy arrays (metres, radians unless a name says degrees)."""

from __future__ import annotations

import numpy as np

from selfpose.objects.model import ObjectModel
from selfpose.objects.symmetry import symmetric_angle


def rotation_error(R_est: np.ndarray, R_gt: np.ndarray, model: ObjectModel) -> float:
    """Symmetry-aware rotation error (rad) of ``R_cam_obj`` estimates (:func:`selfpose.objects.symmetry.symmetric_angle`).

    ``NONE``: the geodesic angle. ``AXIAL``: the angle between the images of the
    symmetry axis (rotation about it is free). ``DISCRETE``: the smallest geodesic
    angle over the object's symmetry rotations S, min_S ∠(R_est, R_gt·S).
    """
    return symmetric_angle(R_est, R_gt, model)


def add(R_est, t_est, R_gt, t_gt, points: np.ndarray) -> float:
    """ADD (m): mean distance between model points (N, 3) under the two poses."""
    p_est = points @ np.asarray(R_est).T + t_est
    p_gt = points @ np.asarray(R_gt).T + t_gt
    return float(np.linalg.norm(p_est - p_gt, axis=1).mean())


def add_s(R_est, t_est, R_gt, t_gt, points: np.ndarray) -> float:
    """ADD-S (m): mean distance from each ground-truth-posed point to the closest estimated-posed point."""
    from scipy.spatial import cKDTree

    p_est = points @ np.asarray(R_est).T + t_est
    p_gt = points @ np.asarray(R_gt).T + t_gt
    d, _ = cKDTree(p_est).query(p_gt)
    return float(d.mean())
