"""Rotations of torch tensors, batched over leading dimensions: :mod:`selfpose.rotations` for tensors.

Same names, shapes, units (radians) and conventions as the numpy side
(quaternions scalar-last ``(x, y, z, w)``), on any device and dtype, with
gradients. The conversions are roma's; the geodesic angle is our own, because
roma's (arcsin of the Frobenius distance) loses up to 6e-4 rad near π in
float32, where atan2 stays at rounding (measured against float64, 2026-12).

A separate module from the numpy side because importing roma imports torch and
``torch._dynamo`` (about 1.1 s and 70 MB more than torch alone, measured on 2
cores), which the world's and the data's numpy code should not pay.
"""

from __future__ import annotations

import roma
import torch


def rotvec_to_matrix(rotvec: torch.Tensor) -> torch.Tensor:
    """Exponential map: rotation vectors (..., 3) (axis × angle, radians) → rotation matrices (..., 3, 3)."""
    return roma.rotvec_to_rotmat(rotvec)


def matrix_to_rotvec(R: torch.Tensor) -> torch.Tensor:
    """Logarithm map: rotation matrices (..., 3, 3) → rotation vectors (..., 3), angle (norm) in [0, π] radians."""
    return roma.rotmat_to_rotvec(R)


def quaternion_to_matrix(quaternion_xyzw: torch.Tensor) -> torch.Tensor:
    """Quaternions (..., 4), scalar-last ``(x, y, z, w)`` → rotations (..., 3, 3); normalised first, like the numpy side."""
    q = quaternion_xyzw / torch.linalg.vector_norm(quaternion_xyzw, dim=-1, keepdim=True)
    return roma.unitquat_to_rotmat(q)


def matrix_to_quaternion(R: torch.Tensor) -> torch.Tensor:
    """Rotations (..., 3, 3) → unit quaternions (..., 4), scalar-last ``(x, y, z, w)``, sign as roma chooses it."""
    return roma.rotmat_to_unitquat(R)


def rotation_angle(R_a: torch.Tensor, R_b: torch.Tensor) -> torch.Tensor:
    """Geodesic angle (...) in radians, in [0, π], between rotations R_a and R_b (..., 3, 3) (they broadcast).

    ``atan2(sin θ, cos θ)`` of ``R = R_aᵀ R_b``, as :func:`selfpose.rotations.rotation_angle`.
    """
    R = R_a.transpose(-1, -2) @ R_b
    cos = (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0
    skew = torch.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], dim=-1)
    sin = torch.linalg.vector_norm(skew, dim=-1) / 2.0
    return torch.atan2(sin, cos)
