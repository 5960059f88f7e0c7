"""The discrete rotation grid of PoseRBPF: viewpoint elevation × azimuth × in-plane rotation.

A rotation ``R_cam_obj`` is split into a viewpoint (where the camera sits on a
sphere around the object, as elevation θ from the object's +z axis and azimuth
φ about it) and an in-plane rotation ψ of the image about the optical axis::

    R_cam_obj = Rz(ψ) · R_view(θ, φ)

``R_view(θ, φ)`` is the rotation of a camera at direction
d = (sin θ cos φ, sin θ sin φ, cos θ) from the object centre, looking at it,
with the object's +z axis pointing up in the image. Rotating the RoI image by ψ
about its centre is exactly ``Rz(ψ)`` for an object on the optical axis, which
is how codebooks get their in-plane entries cheaply.

Elevation bins are centred (θ_i = (i + ½)·step, so no bin sits on a pole where
azimuth and in-plane rotation coincide); azimuth and in-plane bins start at 0.
With a 5° step the grid is 36 × 72 × 72 = 186,624 rotations (PoseRBPF: 37 × 72 × 72
with poles); with 10°, 18 × 36 × 36 = 23,328. A distribution over rotations is an
array of shape ``grid.shape`` (or flattened, ``grid.size``).
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import cached_property

import numpy as np

from selfpose.rotations import rot_z


def view_rotation(elevation: np.ndarray, azimuth: np.ndarray) -> np.ndarray:
    """``R_view`` (..., 3, 3): rotation camera ← object for a camera at (θ, φ) looking at the object.

    Camera axes in the object frame: z = −d (towards the centre), x = z × ẑ_obj normalised, y = z × x.
    """
    el = np.asarray(elevation, dtype=np.float64)
    az = np.asarray(azimuth, dtype=np.float64)
    d = np.stack([np.sin(el) * np.cos(az), np.sin(el) * np.sin(az), np.cos(el)], axis=-1)
    z = -d
    up = np.broadcast_to(np.array([0.0, 0.0, 1.0]), z.shape)
    x = np.cross(z, up)
    x /= np.linalg.norm(x, axis=-1, keepdims=True)
    y = np.cross(z, x)
    R_obj_cam = np.stack([x, y, z], axis=-1)  # columns: camera axes in the object frame
    return np.swapaxes(R_obj_cam, -1, -2)


def decompose(R_cam_obj: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Inverse of the grid's parameterisation: (θ, φ, ψ) in radians for rotations (..., 3, 3).

    θ ∈ [0, π], φ ∈ [0, 2π), ψ ∈ [0, 2π).
    """
    R = np.asarray(R_cam_obj, dtype=np.float64)
    d = -R[..., 2, :]  # the camera's z axis in the object frame is −d
    el = np.arccos(np.clip(d[..., 2], -1.0, 1.0))
    az = np.mod(np.arctan2(d[..., 1], d[..., 0]), 2 * np.pi)
    M = R @ np.swapaxes(view_rotation(el, az), -1, -2)  # = Rz(ψ)
    ip = np.mod(np.arctan2(M[..., 1, 0], M[..., 0, 0]), 2 * np.pi)
    return el, az, ip


@dataclass(frozen=True)
class RotationGrid:
    """Elevation × azimuth × in-plane grid with ``step_deg`` spacing on every axis (a divisor of 180)."""

    step_deg: float = 10.0

    def __post_init__(self) -> None:
        n = 180.0 / self.step_deg
        if self.step_deg <= 0 or abs(n - round(n)) > 1e-9:
            raise ValueError(f"rotation grid step must divide 180°, got {self.step_deg}")

    @property
    def step(self) -> float:
        return np.radians(self.step_deg)

    @property
    def shape(self) -> tuple[int, int, int]:
        n = round(180.0 / self.step_deg)
        return (n, 2 * n, 2 * n)

    @property
    def size(self) -> int:
        a, b, c = self.shape
        return a * b * c

    @property
    def n_views(self) -> int:
        """Number of viewpoints (elevation × azimuth), each with ``shape[2]`` in-plane rotations."""
        return self.shape[0] * self.shape[1]

    def angles(self, index: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(θ, φ, ψ) radians of flat indices (...)."""
        i, j, k = np.unravel_index(np.asarray(index), self.shape)
        return (i + 0.5) * self.step, j * self.step, k * self.step

    def rotations(self, index: np.ndarray | None = None) -> np.ndarray:
        """``R_cam_obj`` (..., 3, 3) of flat indices (all of them, (size, 3, 3), when None)."""
        if index is None:
            return self.all_rotations
        el, az, ip = self.angles(index)
        return rot_z(ip) @ view_rotation(el, az)

    @cached_property
    def all_rotations(self) -> np.ndarray:
        el, az, ip = self.angles(np.arange(self.size))
        return rot_z(ip) @ view_rotation(el, az)

    def view_rotations(self) -> np.ndarray:
        """``R_view`` (n_views, 3, 3) of every viewpoint (in-plane 0), in flat view order."""
        i, j = np.unravel_index(np.arange(self.n_views), self.shape[:2])
        return view_rotation((i + 0.5) * self.step, j * self.step)

    def nearest(self, R_cam_obj: np.ndarray) -> np.ndarray:
        """Flat index (...) of the grid cell whose parameters are closest to each rotation's (θ, φ, ψ)."""
        el, az, ip = decompose(R_cam_obj)
        n_el, n_az, n_ip = self.shape
        i = np.clip(np.floor(el / self.step), 0, n_el - 1).astype(np.int64)
        j = np.mod(np.round(az / self.step), n_az).astype(np.int64)
        k = np.mod(np.round(ip / self.step), n_ip).astype(np.int64)
        return np.ravel_multi_index((i, j, k), self.shape)
