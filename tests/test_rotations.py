"""The rotation layer against identities: orthonormality, exp/log and quaternion round trips, composition,
geodesic angles, smallest rotations between vectors, URDF roll-pitch-yaw, uniform sampling, SVD projection,
and the torch side against the numpy side."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest
import torch

from selfpose import rotations_torch as rt
from selfpose.data.synthetic import random_rotation
from selfpose.geometry import intrinsics
from selfpose.perception.roi import ray_rotation
from selfpose.rotations import (
    axis_angle,
    matrix_to_quaternion,
    matrix_to_rotvec,
    project_to_so3,
    quaternion_to_matrix,
    random_rotations,
    rot_x,
    rot_y,
    rot_z,
    rotation_angle,
    rotation_between,
    rotvec_to_matrix,
    rpy_matrix,
)

BATCH = (4, 5)


def unit(v):
    return v / np.linalg.norm(v, axis=-1, keepdims=True)


def assert_rotations(R, shape=BATCH):
    assert R.shape == (*shape, 3, 3)
    np.testing.assert_allclose(R @ np.swapaxes(R, -1, -2), np.broadcast_to(np.eye(3), R.shape), atol=1e-12)
    np.testing.assert_allclose(np.linalg.det(R), 1.0, atol=1e-12)


def test_every_constructor_gives_proper_rotations_with_the_batch_shape():
    rng = np.random.default_rng(0)
    assert_rotations(rotvec_to_matrix(rng.normal(size=(*BATCH, 3)) * 3))
    assert_rotations(axis_angle(rng.normal(size=(*BATCH, 3)), rng.uniform(-10, 10, BATCH)))
    assert_rotations(quaternion_to_matrix(rng.normal(size=(*BATCH, 4))))
    assert_rotations(rpy_matrix(rng.uniform(-4, 4, (*BATCH, 3))))
    assert_rotations(rotation_between(rng.normal(size=(*BATCH, 3)), rng.normal(size=(*BATCH, 3))))
    assert_rotations(project_to_so3(rng.normal(size=(*BATCH, 3, 3))))
    for rot in (rot_x, rot_y, rot_z):
        assert_rotations(rot(rng.uniform(-10, 10, BATCH)))
    assert_rotations(random_rotations(rng, 7), (7,))
    assert axis_angle((0, 0, 1), 0.3).shape == (3, 3)  # no batch in, no batch out
    assert rotvec_to_matrix(np.zeros((0, 3))).shape == (0, 3, 3)


def test_axis_angle_is_right_handed_and_fixes_its_axis():
    np.testing.assert_allclose(axis_angle((0, 0, 1), np.pi / 2) @ [1, 0, 0], [0, 1, 0], atol=1e-15)
    np.testing.assert_allclose(axis_angle((1, 0, 0), np.pi / 2) @ [0, 1, 0], [0, 0, 1], atol=1e-15)
    rng = np.random.default_rng(1)
    axes = rng.normal(size=(50, 3))
    R = axis_angle(axes, rng.uniform(-7, 7, 50))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, axes), axes, atol=1e-12)
    with pytest.raises(ValueError, match="zero vector"):
        axis_angle((0, 0, 0), 1.0)


def test_rotations_about_one_axis_compose_by_adding_angles():
    rng = np.random.default_rng(2)
    a = rng.normal(size=(*BATCH, 3))
    x, y = rng.uniform(-4, 4, BATCH), rng.uniform(-4, 4, BATCH)
    np.testing.assert_allclose(axis_angle(a, x) @ axis_angle(a, y), axis_angle(a, x + y), atol=1e-12)
    np.testing.assert_allclose(axis_angle(a, x) @ axis_angle(a, -x), np.broadcast_to(np.eye(3), (*BATCH, 3, 3)), atol=1e-12)
    np.testing.assert_allclose(axis_angle(a, x + 2 * np.pi), axis_angle(a, x), atol=1e-12)


def test_coordinate_rotations_are_axis_angle_about_the_axes():
    angles = np.linspace(-7, 7, 29)
    for i, rot in enumerate((rot_x, rot_y, rot_z)):
        np.testing.assert_allclose(rot(angles), axis_angle(np.eye(3)[i], angles), atol=1e-12)
    assert rot_z(0.3).shape == (3, 3)


def test_exp_and_log_maps_invert_each_other():
    rng = np.random.default_rng(3)
    v = unit(rng.normal(size=(*BATCH, 3))) * rng.uniform(0, np.pi - 1e-6, BATCH)[..., None]
    np.testing.assert_allclose(matrix_to_rotvec(rotvec_to_matrix(v)), v, atol=1e-12)
    R = random_rotations(rng, 100)
    np.testing.assert_allclose(rotvec_to_matrix(matrix_to_rotvec(R)), R, atol=1e-12)
    assert np.all(np.linalg.norm(matrix_to_rotvec(R), axis=-1) <= np.pi + 1e-12)
    # the exponential is Rodrigues' formula
    K = np.array([[0, -v[0, 0, 2], v[0, 0, 1]], [v[0, 0, 2], 0, -v[0, 0, 0]], [-v[0, 0, 1], v[0, 0, 0], 0]])
    th = np.linalg.norm(v[0, 0])
    Kn = K / th
    np.testing.assert_allclose(rotvec_to_matrix(v[0, 0]), np.eye(3) + np.sin(th) * Kn + (1 - np.cos(th)) * Kn @ Kn, atol=1e-14)


def test_quaternions_are_scalar_last_and_round_trip():
    theta = 0.7
    q = np.array([0.0, 0.0, np.sin(theta / 2), np.cos(theta / 2)])  # x y z w
    np.testing.assert_allclose(quaternion_to_matrix(q), rot_z(theta), atol=1e-15)
    rng = np.random.default_rng(4)
    R = random_rotations(rng, 200).reshape(10, 20, 3, 3)
    np.testing.assert_allclose(quaternion_to_matrix(matrix_to_quaternion(R)), R, atol=1e-12)
    qs = unit(rng.normal(size=(*BATCH, 4)))
    back = matrix_to_quaternion(quaternion_to_matrix(qs))
    sign = np.sign(np.sum(back * qs, axis=-1, keepdims=True))
    np.testing.assert_allclose(back * sign, qs, atol=1e-12)  # q and −q are one rotation
    canonical = matrix_to_quaternion(quaternion_to_matrix(qs), canonical=True)
    assert np.all(canonical[..., 3] >= 0)
    np.testing.assert_allclose(np.linalg.norm(canonical, axis=-1), 1.0, atol=1e-12)
    # PyBullet reads the same order
    for qq in qs.reshape(-1, 4)[:5]:
        np.testing.assert_allclose(np.reshape(p.getMatrixFromQuaternion(qq.tolist()), (3, 3)), quaternion_to_matrix(qq), atol=1e-12)


def test_rotation_angle_is_the_symmetric_geodesic_distance():
    rng = np.random.default_rng(5)
    axes = rng.normal(size=(*BATCH, 3))
    angles = rng.uniform(0, np.pi, BATCH)
    R0 = random_rotations(rng, 20).reshape(*BATCH, 3, 3)
    R1 = R0 @ axis_angle(axes, angles)
    np.testing.assert_allclose(rotation_angle(R0, R1), angles, atol=1e-12)
    np.testing.assert_allclose(rotation_angle(R1, R0), angles, atol=1e-12)
    # invariant under rotating both from either side
    G = random_rotations(rng, 1)[0]
    np.testing.assert_allclose(rotation_angle(G @ R0, G @ R1), angles, atol=1e-12)
    np.testing.assert_allclose(rotation_angle(R0 @ G, R1 @ G), angles, atol=1e-12)
    # angles beyond π come back as the shorter way round; broadcasting against one rotation
    np.testing.assert_allclose(rotation_angle(np.eye(3), axis_angle(axes, 2 * np.pi - angles)), angles, atol=1e-12)
    assert rotation_angle(np.eye(3), np.eye(3)) == 0.0


@pytest.mark.parametrize("theta", [1e-9, 1e-6, 1e-3, np.pi - 1e-3, np.pi - 1e-7, np.pi])
def test_rotation_angle_keeps_its_digits_near_zero_and_half_turns(theta):
    # arccos of the trace alone gives 0 for 1e-9 and is off by ~1e-9 just below π
    R = axis_angle((1.0, 2.0, -0.5), theta)
    assert rotation_angle(np.eye(3), R) == pytest.approx(theta, rel=1e-9, abs=1e-15)


def test_rotation_between_maps_a_onto_b_by_the_smallest_rotation():
    rng = np.random.default_rng(6)
    a, b = unit(rng.normal(size=(*BATCH, 3))), unit(rng.normal(size=(*BATCH, 3)))
    R = rotation_between(a, b)
    np.testing.assert_allclose(np.einsum("...ij,...j->...i", R, a), b, atol=1e-12)
    # smallest: the angle between the vectors, about an axis perpendicular to both
    np.testing.assert_allclose(rotation_angle(np.eye(3), R), np.arccos(np.clip(np.sum(a * b, -1), -1, 1)), atol=1e-9)
    axis = unit(matrix_to_rotvec(R))
    np.testing.assert_allclose(np.sum(axis * a, -1), 0.0, atol=1e-12)
    np.testing.assert_allclose(np.sum(axis * b, -1), 0.0, atol=1e-12)
    # lengths do not matter
    np.testing.assert_allclose(rotation_between(3 * a, 0.1 * b), R, atol=1e-12)


def test_rotation_between_equal_and_opposite_vectors():
    rng = np.random.default_rng(7)
    a = unit(rng.normal(size=(20, 3)))
    a = np.concatenate([a, np.eye(3), -np.eye(3)])
    np.testing.assert_allclose(rotation_between(a, a), np.broadcast_to(np.eye(3), (len(a), 3, 3)), atol=1e-15)
    R = rotation_between(a, -a)
    assert_rotations(R, (len(a),))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", R, a), -a, atol=1e-12)
    np.testing.assert_allclose(rotation_angle(np.eye(3), R), np.pi, atol=1e-12)
    # nearly opposite: the rounding in a × b must not tilt the half turn away from b
    b = unit(-a + 1e-13 * rng.normal(size=a.shape))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rotation_between(a, b), a), b, atol=1e-12)
    b = unit(a + 1e-13 * rng.normal(size=a.shape))
    np.testing.assert_allclose(np.einsum("nij,nj->ni", rotation_between(a, b), a), b, atol=1e-15)


def test_rpy_is_urdf_fixed_axis_xyz():
    rng = np.random.default_rng(8)
    rpy = rng.uniform(-np.pi, np.pi, (*BATCH, 3))
    expected = rot_z(rpy[..., 2]) @ rot_y(rpy[..., 1]) @ rot_x(rpy[..., 0])
    np.testing.assert_allclose(rpy_matrix(rpy), expected, atol=1e-12)
    # PyBullet, which reads URDF origins, agrees
    for r in rpy.reshape(-1, 3)[:5]:
        q = p.getQuaternionFromEuler(r.tolist())
        np.testing.assert_allclose(np.reshape(p.getMatrixFromQuaternion(q), (3, 3)), rpy_matrix(r), atol=1e-12)
    assert rpy_matrix([0.1, 0.2, 0.3]).shape == (3, 3)


def test_random_rotations_are_uniform_and_seeded():
    R = random_rotations(np.random.default_rng(9), 20000)
    assert_rotations(R, (20000,))
    # E[R] = 0 under the Haar measure; each entry has standard deviation 1/√3, so 5σ ≈ 0.02 here
    assert np.abs(R.mean(axis=0)).max() < 0.02
    # the angle of a uniform rotation has density (1 − cos θ)/π on [0, π], mean π/2 + 2/π
    assert rotation_angle(np.eye(3), R).mean() == pytest.approx(np.pi / 2 + 2 / np.pi, abs=0.02)
    np.testing.assert_array_equal(random_rotations(np.random.default_rng(3), 5), random_rotations(np.random.default_rng(3), 5))


def test_project_to_so3_finds_the_nearest_rotation():
    rng = np.random.default_rng(10)
    R = random_rotations(rng, 20).reshape(*BATCH, 3, 3)
    np.testing.assert_allclose(project_to_so3(R), R, atol=1e-12)
    np.testing.assert_allclose(project_to_so3(2.5 * R), R, atol=1e-12)
    M = R + 0.05 * rng.normal(size=R.shape)
    P = project_to_so3(M)
    assert_rotations(P)
    # no rotation nearby is closer in the Frobenius norm
    for _ in range(20):
        Q = P @ rotvec_to_matrix(0.02 * rng.normal(size=(*BATCH, 3)))
        assert np.all(np.linalg.norm(M - P, axis=(-2, -1)) <= np.linalg.norm(M - Q, axis=(-2, -1)) + 1e-12)
    # a reflection projects to a proper rotation
    assert np.linalg.det(project_to_so3(np.diag([1.0, 1.0, -1.0]))) == pytest.approx(1.0)


def test_torch_side_agrees_with_numpy():
    rng = np.random.default_rng(11)
    v = unit(rng.normal(size=(*BATCH, 3))) * rng.uniform(0, 3, BATCH)[..., None]
    R = rotvec_to_matrix(v)
    Rt = rt.rotvec_to_matrix(torch.from_numpy(v))
    np.testing.assert_allclose(Rt.numpy(), R, atol=1e-12)
    np.testing.assert_allclose(rt.matrix_to_rotvec(torch.from_numpy(R)).numpy(), v, atol=1e-10)
    q = rt.matrix_to_quaternion(torch.from_numpy(R)).numpy()
    q_np = matrix_to_quaternion(R)
    np.testing.assert_allclose(q * np.sign(np.sum(q * q_np, -1, keepdims=True)), q_np, atol=1e-12)
    q_raw = rng.normal(size=(*BATCH, 4))
    np.testing.assert_allclose(rt.quaternion_to_matrix(torch.from_numpy(q_raw)).numpy(), quaternion_to_matrix(q_raw), atol=1e-12)
    R2 = random_rotations(rng, 20).reshape(*BATCH, 3, 3)
    np.testing.assert_allclose(rt.rotation_angle(torch.from_numpy(R), torch.from_numpy(R2)).numpy(), rotation_angle(R, R2), atol=1e-12)


def test_torch_rotation_angle_in_float32_stays_accurate_near_a_half_turn_and_has_gradients():
    theta = np.array([1e-3, 0.5, np.pi - 1e-3, np.pi - 1e-4])
    R = axis_angle(np.ones(3), theta)
    got = rt.rotation_angle(torch.eye(3), torch.from_numpy(R).float()).double().numpy()
    np.testing.assert_allclose(got, theta, atol=1e-6)  # roma's arcsin form is off by 6e-4 at π − 1e-4
    X = torch.from_numpy(R[1]).requires_grad_(True)
    rt.rotation_angle(torch.from_numpy(R[1]), X).backward()
    assert torch.isfinite(X.grad).all()  # at zero angle the gradient is 0, not NaN
    Y = torch.from_numpy(R[0]).requires_grad_(True)
    rt.rotation_angle(torch.from_numpy(R[1]), Y).backward()
    assert torch.isfinite(Y.grad).all() and Y.grad.abs().max() > 0


# -- users of the layer keep their meaning --------------------------------------------------------


def test_synthetic_random_rotation_is_the_quaternion_of_four_normal_draws():
    # the draw that cached data and trained networks saw: 4 normals read as (w, x, y, z)
    for seed in range(5):
        rng, ref = np.random.default_rng(seed), np.random.default_rng(seed)
        for _ in range(10):
            w, x, y, z = unit(ref.normal(size=4))
            expected = np.array([
                [1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)],
            ])
            np.testing.assert_allclose(random_rotation(rng), expected, atol=1e-15)
        assert rng.random() == ref.random()  # and nothing more was drawn


def test_ray_rotation_turns_the_optical_axis_onto_the_pixel_ray():
    K = intrinsics(600.0, 580.0, 320.0, 240.0)
    np.testing.assert_allclose(ray_rotation(K, 320.0, 240.0), np.eye(3), atol=1e-15)
    for u, v in [(0.0, 0.0), (639.0, 479.0), (100.0, 400.0), (2000.0, -900.0)]:
        R = ray_rotation(K, u, v)
        ray = unit(np.linalg.solve(K, [u, v, 1.0]))
        np.testing.assert_allclose(R @ [0, 0, 1], ray, atol=1e-15)
        assert matrix_to_rotvec(R)[2] == pytest.approx(0.0, abs=1e-15)  # no twist about the optical axis
