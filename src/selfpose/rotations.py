"""Rotations in numpy, batched over leading dimensions: the one place selfpose does rotation math.

Built on :class:`scipy.spatial.transform.Rotation`. Every function takes arrays
with any leading batch shape ``...`` and returns the same batch shape:
rotation matrices are (..., 3, 3), rotation vectors and axes (..., 3), angles
(...) in radians, quaternions (..., 4).

Conventions:

- A rotation matrix R maps vectors of the rotated frame to the reference frame
  (``R_a_b`` maps frame-b coordinates to frame a, as in ``T_a_b``).
- Quaternions are scalar-last, ``(x, y, z, w)``, as PyBullet and scipy use them.
- Roll-pitch-yaw is URDF's: fixed-axis x, then y, then z, so
  ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``.

The torch side (tensors, e.g. the particle filter's particles) is
:mod:`selfpose.rotations_torch`; importing torch costs a second or more, which
the world and data code that use this module should not pay.
"""

from __future__ import annotations

import numpy as np
from scipy.spatial.transform import Rotation


def _batched(array: np.ndarray, tail: tuple[int, ...]) -> tuple[np.ndarray, tuple[int, ...]]:
    """(array reshaped to (N, *tail), its batch shape): scipy takes one flat batch dimension."""
    array = np.asarray(array, dtype=np.float64)
    if array.shape[array.ndim - len(tail):] != tail:
        raise ValueError(f"expected an array of shape (..., {', '.join(map(str, tail))}), got {array.shape}")
    batch = array.shape[: array.ndim - len(tail)]
    return array.reshape((-1, *tail)), batch


def rotvec_to_matrix(rotvec: np.ndarray) -> np.ndarray:
    """Exponential map: rotation vectors (..., 3) (axis × angle, radians) → rotation matrices (..., 3, 3)."""
    flat, batch = _batched(rotvec, (3,))
    return Rotation.from_rotvec(flat).as_matrix().reshape((*batch, 3, 3))


def matrix_to_rotvec(R: np.ndarray) -> np.ndarray:
    """Logarithm map: rotation matrices (..., 3, 3) → rotation vectors (..., 3), angle (norm) in [0, π] radians."""
    flat, batch = _batched(R, (3, 3))
    return Rotation.from_matrix(flat).as_rotvec().reshape((*batch, 3))


def axis_angle(axis: np.ndarray, angle: np.ndarray) -> np.ndarray:
    """Rotations (..., 3, 3) by ``angle`` (...) radians about ``axis`` (..., 3), right-handed.

    ``axis`` need not be unit length (it is normalised) but must not be zero;
    axes and angles broadcast against each other.
    """
    axis = np.asarray(axis, dtype=np.float64)
    norm = np.linalg.norm(axis, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise ValueError("axis_angle: the rotation axis is the zero vector")
    angle = np.asarray(angle, dtype=np.float64)
    return rotvec_to_matrix(axis / norm * angle[..., None])


def _coordinate_rotation(angle: np.ndarray, i: int) -> np.ndarray:
    """Rotations (..., 3, 3) by ``angle`` (...) radians about coordinate axis ``i`` (0, 1, 2 for x, y, z)."""
    angle = np.asarray(angle, dtype=np.float64)
    c, s = np.cos(angle), np.sin(angle)
    j, k = (i + 1) % 3, (i + 2) % 3
    R = np.zeros(angle.shape + (3, 3))
    # closed form, so that entries are exactly cos and sin (the rotation grid's cells are built from them)
    R[..., i, i] = 1.0
    R[..., j, j], R[..., j, k], R[..., k, j], R[..., k, k] = c, -s, s, c
    return R


def rot_x(angle: np.ndarray) -> np.ndarray:
    """Rotations about x, (..., 3, 3), for angles (...) in radians."""
    return _coordinate_rotation(angle, 0)


def rot_y(angle: np.ndarray) -> np.ndarray:
    """Rotations about y, (..., 3, 3), for angles (...) in radians."""
    return _coordinate_rotation(angle, 1)


def rot_z(angle: np.ndarray) -> np.ndarray:
    """Rotations about z, (..., 3, 3), for angles (...) in radians."""
    return _coordinate_rotation(angle, 2)


def rpy_matrix(rpy: np.ndarray) -> np.ndarray:
    """URDF roll-pitch-yaw (..., 3) radians → rotations (..., 3, 3): ``R = Rz(yaw) · Ry(pitch) · Rx(roll)``.

    That is rotations about the fixed x, then y, then z axes (scipy's extrinsic ``"xyz"``).
    """
    flat, batch = _batched(rpy, (3,))
    return Rotation.from_euler("xyz", flat).as_matrix().reshape((*batch, 3, 3))


def quaternion_to_matrix(quaternion_xyzw: np.ndarray) -> np.ndarray:
    """Quaternions (..., 4), scalar-last ``(x, y, z, w)`` as in PyBullet and scipy → rotations (..., 3, 3).

    Quaternions are normalised first; q and −q give the same rotation.
    """
    flat, batch = _batched(quaternion_xyzw, (4,))
    return Rotation.from_quat(flat).as_matrix().reshape((*batch, 3, 3))


def matrix_to_quaternion(R: np.ndarray, canonical: bool = False) -> np.ndarray:
    """Rotations (..., 3, 3) → unit quaternions (..., 4), scalar-last ``(x, y, z, w)`` as in PyBullet and scipy.

    Of the two quaternions of a rotation, ``canonical=True`` returns the one with
    w ≥ 0; otherwise the sign is scipy's choice (the one its conversion finds stablest).
    """
    flat, batch = _batched(R, (3, 3))
    return Rotation.from_matrix(flat).as_quat(canonical=canonical).reshape((*batch, 4))


def rotation_angle(R_a: np.ndarray, R_b: np.ndarray) -> np.ndarray:
    """Geodesic angle (...) in radians, in [0, π], between rotations R_a and R_b (..., 3, 3) (they broadcast).

    The angle of ``R = R_aᵀ R_b`` as ``atan2(sin θ, cos θ)`` with ``cos θ = (tr R − 1) / 2``
    and ``sin θ`` the norm of R's skew part: accurate to rounding over the whole
    range, where ``arccos`` of the trace alone loses half the digits near 0 and π.
    """
    R_a = np.asarray(R_a, dtype=np.float64)
    R_b = np.asarray(R_b, dtype=np.float64)
    R = np.swapaxes(R_a, -1, -2) @ R_b
    cos = (R[..., 0, 0] + R[..., 1, 1] + R[..., 2, 2] - 1.0) / 2.0
    skew = np.stack([R[..., 2, 1] - R[..., 1, 2], R[..., 0, 2] - R[..., 2, 0], R[..., 1, 0] - R[..., 0, 1]], axis=-1)
    sin = np.linalg.norm(skew, axis=-1) / 2.0
    return np.arctan2(sin, cos)


def _perpendicular(a: np.ndarray) -> np.ndarray:
    """Unit vectors (..., 3) perpendicular to unit vectors ``a`` (..., 3)."""
    # cross with the coordinate axis least aligned with a, which is never close to parallel
    e = np.eye(3)[np.argmin(np.abs(a), axis=-1)]
    p = np.cross(a, e)
    return p / np.linalg.norm(p, axis=-1, keepdims=True)


def rotation_between(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """The smallest rotations R (..., 3, 3) with ``R a = b``, for directions a and b (..., 3) (they broadcast).

    a and b need not be unit length (they are normalised). The rotation is about
    a × b by the angle between them; for a = b it is the identity, for a = −b a
    half turn about an axis perpendicular to a (any such axis is smallest; this
    one is deterministic).
    """
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a, b = np.broadcast_arrays(a / np.linalg.norm(a, axis=-1, keepdims=True), b / np.linalg.norm(b, axis=-1, keepdims=True))
    v = np.cross(a, b)
    angle = np.arctan2(np.linalg.norm(v, axis=-1), np.sum(a * b, axis=-1))
    # Keep the axis exactly perpendicular to a: near a = −b, a × b is mostly rounding and
    # its component along a would tilt the half turn away from b. Its direction within
    # the plane ⟂ a then matters only as much as sin(angle), which is as small.
    v = v - np.sum(v * a, axis=-1, keepdims=True) * a
    n = np.linalg.norm(v, axis=-1, keepdims=True)
    ok = n > np.finfo(np.float64).tiny
    axis = np.where(ok, v / np.where(ok, n, 1.0), _perpendicular(a))
    return rotvec_to_matrix(axis * angle[..., None])


def random_rotations(rng: np.random.Generator, n: int) -> np.ndarray:
    """``n`` rotations (n, 3, 3) drawn uniformly (Haar measure on SO(3)) from ``rng``."""
    return Rotation.random(n, rng=rng).as_matrix().reshape(n, 3, 3)


def project_to_so3(M: np.ndarray) -> np.ndarray:
    """Nearest rotations (..., 3, 3), in the Frobenius norm, to matrices M (..., 3, 3) (SVD, det fixed to +1)."""
    M = np.asarray(M, dtype=np.float64)
    U, _, Vt = np.linalg.svd(M)
    d = np.sign(np.linalg.det(U @ Vt))
    d = np.where(d == 0, 1.0, d)
    # flipping the direction of the smallest singular value is the cheapest way to det +1
    U = U.copy()
    U[..., :, 2] *= d[..., None]
    return U @ Vt
