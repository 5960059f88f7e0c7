"""Symmetry transformations of an object's shape, for symmetry-aware rotation errors.

For a ``DISCRETE`` object, the group is found among the 24 rotations that map
the axes onto themselves (what boxes, bricks and flat tools can have): a
rotation belongs to it when it maps the mesh onto itself, judged by the mean
distance of sampled surface points to the surface after the rotation (under ``tolerance`` × diameter).
``AXIAL`` objects are symmetric under every rotation about the model z axis
and are handled in closed form by the error functions.
"""

from __future__ import annotations

from itertools import permutations, product

import numpy as np

from selfpose.objects.model import ObjectModel, Symmetry
from selfpose.rotations import rotation_angle


def axis_rotations() -> np.ndarray:
    """The 24 proper rotations (24, 3, 3) that permute and flip the coordinate axes."""
    out = []
    for perm in permutations(range(3)):
        for signs in product((1, -1), repeat=3):
            R = np.zeros((3, 3))
            R[np.arange(3), perm] = signs
            if np.linalg.det(R) > 0:
                out.append(R)
    return np.array(out)


_GROUPS: dict[tuple[str, float], np.ndarray] = {}


def _shape_group(model: ObjectModel, tolerance: float) -> np.ndarray:
    """Axis rotations about the bounding-box centre that map sampled surface points onto the surface."""
    import trimesh

    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    pts, _ = trimesh.sample.sample_surface(mesh, 400, seed=np.random.default_rng(0))
    pts = np.asarray(pts)
    centre = 0.5 * (model.vertices.max(0) + model.vertices.min(0)).astype(np.float64)

    def off_surface(R: np.ndarray) -> float:
        _, dist, _ = trimesh.proximity.closest_point(mesh, (pts - centre) @ R.T + centre)
        return float(dist.mean())

    keep = [R for R in axis_rotations() if off_surface(R) < tolerance * model.diameter]
    return np.array(keep) if keep else np.eye(3)[None]


def symmetry_rotations(model: ObjectModel, tolerance: float = 0.01) -> np.ndarray:
    """Rotations (G, 3, 3) in the object frame that leave ``model``'s shape unchanged.

    Always contains the identity. ``NONE`` objects get only the identity (their
    appearance breaks any shape symmetry); ``AXIAL`` objects get the axis
    rotations that also qualify (the continuous part is handled separately).
    """
    if model.symmetry is Symmetry.NONE:
        return np.eye(3)[None]
    key = (model.content_hash, tolerance)
    if key not in _GROUPS:
        _GROUPS[key] = _shape_group(model, tolerance)
    return _GROUPS[key]


def symmetric_angle(R_a: np.ndarray, R_b: np.ndarray, model: ObjectModel) -> float:
    """The angle (rad) between two rotations ``R_cam_obj`` (3, 3) of ``model`` that its shape's symmetry cannot tell apart.

    ``NONE``: the geodesic angle. ``AXIAL``: the angle between the images of the
    symmetry axis (rotation about it is free). ``DISCRETE``: the smallest geodesic
    angle over the object's symmetry rotations S, min_S ∠(R_a, R_b·S).
    """
    if model.symmetry is Symmetry.AXIAL:
        a, b = np.asarray(R_a)[:, 2], np.asarray(R_b)[:, 2]
        return float(np.arccos(np.clip(a @ b, -1.0, 1.0)))
    return float(rotation_angle(R_a, np.asarray(R_b) @ symmetry_rotations(model)).min())
