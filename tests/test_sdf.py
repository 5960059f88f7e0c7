"""Signed distance fields: values against trimesh, signs on holed meshes, gradients, the outside, the cache."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from selfpose.estimation import sdf as sdf_module
from selfpose.estimation.sdf import SignedDistanceField, build_sdf, cached_sdf, grid_voxel, sdf_path, signed_distance
from selfpose.objects.model import Material, ObjectModel

VOXEL = 0.004  # m: coarse, so the grids stay small and the tests fast
PADDING = 0.01  # m


def model_from(mesh: trimesh.Trimesh, name: str) -> ObjectModel:
    mat = Material(vertex_colors=np.full((len(mesh.vertices), 3), 128, np.uint8))
    return ObjectModel(name, mesh.vertices, mesh.faces, mesh.vertex_normals, None, mat, mat)


def trimesh_sd(mesh: trimesh.Trimesh, points: np.ndarray) -> np.ndarray:
    """trimesh's signed distance with our convention (negative inside; trimesh's is positive inside)."""
    return -trimesh.proximity.signed_distance(mesh, points)


def inside_cells(sdf: SignedDistanceField, n: int, rng: np.random.Generator, margin: float = 0.1) -> np.ndarray:
    """(n, 3) points in the grid box, at least ``margin`` voxels from any cell face (finite differences stay in one cell)."""
    cell = rng.integers(0, np.asarray(sdf.shape) - 1, (n, 3))
    return sdf.origin + sdf.voxel * (cell + rng.uniform(margin, 1 - margin, (n, 3)))


MESHES = {
    "sphere": lambda: trimesh.creation.icosphere(subdivisions=3, radius=0.04),
    "box": lambda: trimesh.creation.box(extents=(0.06, 0.04, 0.08)),
    "cylinder": lambda: trimesh.creation.cylinder(radius=0.03, height=0.08, sections=32),
}


@pytest.mark.parametrize("name", list(MESHES))
def test_field_matches_trimesh_on_a_watertight_mesh(name):
    mesh = MESHES[name]()
    model = model_from(mesh, name)
    assert model.is_watertight()
    field = build_sdf(model, voxel=VOXEL, padding=PADDING)
    rng = np.random.default_rng(0)
    points = rng.uniform(field.origin, field.upper, (400, 3))
    ref = trimesh_sd(mesh, points)
    err = np.abs(field.distance(points) - ref)
    near = np.abs(ref) < VOXEL
    far_outside = ref > 1.5 * VOXEL
    assert near.sum() > 20 and far_outside.sum() > 20
    # Measured at 4 mm: near the surface ≤ 0.15 mm (sphere) and ≤ 1.1 mm at box and cylinder edges,
    # where the field has a kink inside a voxel; away from the surface outside ≤ 0.33 mm.
    near_tol = 0.1 * VOXEL if name == "sphere" else 0.5 * VOXEL
    assert err[near].max() < near_tol
    assert err[far_outside].max() < 0.15 * VOXEL
    clear = np.abs(ref) > 0.5 * VOXEL
    np.testing.assert_array_equal(np.sign(field.distance(points[clear])), np.sign(ref[clear]))


def test_grid_nodes_hold_the_exact_distances():
    mesh = MESHES["box"]()
    field = build_sdf(model_from(mesh, "box"), voxel=VOXEL, padding=PADDING)
    rng = np.random.default_rng(1)
    idx = rng.integers(0, np.asarray(field.shape), (50, 3))
    nodes = field.origin + field.voxel * idx
    np.testing.assert_allclose(field.values[tuple(idx.T)], trimesh_sd(mesh, nodes), atol=1e-6)
    np.testing.assert_allclose(field.distance(nodes), field.values[tuple(idx.T)], atol=1e-7)
    # The grid covers the bounding box plus at least the padding on every side.
    assert np.all(field.origin <= mesh.bounds[0] - PADDING + 1e-9)
    assert np.all(field.upper >= mesh.bounds[1] + PADDING - 1e-9)


def holed(mesh: trimesh.Trimesh, drop: np.ndarray) -> trimesh.Trimesh:
    keep = np.ones(len(mesh.faces), bool)
    keep[drop] = False
    return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)


def test_sign_is_right_on_meshes_with_holes():
    radius, height = 0.03, 0.08
    cyl = trimesh.creation.cylinder(radius=radius, height=height, sections=32)
    side = np.argsort(np.linalg.norm(cyl.triangles_center - [radius, 0, 0], axis=1))[:3]
    box = trimesh.creation.box(extents=(0.06, 0.04, 0.08)).subdivide().subdivide()
    bottom = np.flatnonzero(box.triangles_center[:, 2] < -0.04 + 1e-6)  # a scan of a box on a table
    rng = np.random.default_rng(2)
    for name, mesh, solid_sd in (
        ("cylinder with a hole", holed(cyl, side), lambda p: np.maximum(np.linalg.norm(p[:, :2], axis=1) - radius, np.abs(p[:, 2]) - height / 2)),
        ("box without a bottom", holed(box, bottom), lambda p: (np.abs(p) - [0.03, 0.02, 0.04]).max(1)),
    ):
        model = model_from(mesh, name.replace(" ", "_"))
        assert not model.is_watertight()
        lo, hi = mesh.bounds
        inside = (lo + hi) / 2 + (rng.random((300, 3)) - 0.5) * (hi - lo) * 0.6
        inside = inside[solid_sd(inside) < -0.005]
        cand = rng.uniform(lo - 0.008, hi + 0.008, (1500, 3))
        outside = cand[solid_sd(cand) > 0.005]
        assert len(inside) > 100 and len(outside) > 100
        assert np.all(signed_distance(inside, mesh.vertices, mesh.faces) < 0), name
        assert np.all(signed_distance(outside, mesh.vertices, mesh.faces) > 0), name
        field = build_sdf(model, voxel=VOXEL, padding=PADDING)
        assert np.all(field.distance(inside) < 0), name
        assert np.all(field.distance(outside) > 0), name


@pytest.fixture(scope="module")
def sphere_field() -> SignedDistanceField:
    return build_sdf(model_from(MESHES["sphere"](), "sphere"), voxel=VOXEL, padding=PADDING)


def test_gradient_is_the_derivative_of_the_interpolant(sphere_field):
    rng = np.random.default_rng(3)
    inner = inside_cells(sphere_field, 200, rng)
    # Points outside the grid box, along one, two or three clamped axes.
    span = sphere_field.upper - sphere_field.origin
    outer = inside_cells(sphere_field, 200, rng) + rng.choice([-1.0, 0.0, 1.0], (200, 3)) * span
    outer = outer[np.any((outer < sphere_field.origin) | (outer > sphere_field.upper), axis=1)]
    points = np.concatenate([inner, outer])
    _, grad = sphere_field.query(points)
    eps = 1e-6  # m: well inside a cell (points are ≥ 0.1 voxel from its faces)
    numeric = np.stack(
        [(sphere_field.distance(points + eps * e) - sphere_field.distance(points - eps * e)) / (2 * eps) for e in np.eye(3)],
        axis=1,
    )
    np.testing.assert_allclose(grad, numeric, atol=1e-6)
    # Near the surface the gradient of a distance field is close to a unit vector along the normal.
    near_surface = points[:200][np.abs(sphere_field.distance(points[:200])) < VOXEL]
    assert len(near_surface) > 5
    _, g = sphere_field.query(near_surface)
    normal = near_surface / np.linalg.norm(near_surface, axis=1, keepdims=True)
    assert np.all(np.einsum("ij,ij->i", g, normal) > 0.9)


def test_outside_the_grid_the_value_keeps_growing(sphere_field):
    rng = np.random.default_rng(4)
    # Points on the grid box's faces and corners, pushed outward.
    on_box = rng.uniform(sphere_field.origin, sphere_field.upper, (100, 3))
    axis = rng.integers(0, 3, 100)
    side = rng.integers(0, 2, 100).astype(bool)
    on_box[np.arange(100), axis] = np.where(side, sphere_field.upper[axis], sphere_field.origin[axis])
    outward = np.zeros((100, 3))
    outward[np.arange(100), axis] = np.where(side, 1.0, -1.0)
    corner = np.array([sphere_field.upper])
    on_box = np.concatenate([on_box, corner])
    outward = np.concatenate([outward, np.ones((1, 3)) / np.sqrt(3)])
    d0 = sphere_field.distance(on_box)
    for step in (0.001, 0.01, 0.1):
        d, g = sphere_field.query(on_box + step * outward)
        np.testing.assert_allclose(d, d0 + step, atol=1e-9)
        assert np.all(d > d0)
        assert np.all(np.einsum("ij,ij->i", g, outward) >= 1.0 - 1e-9)  # the outward part alone is a unit vector
    # Continuous across the box: just inside and just outside agree.
    np.testing.assert_allclose(sphere_field.distance(on_box - 1e-9 * outward), d0, atol=1e-8)


def test_query_shapes_and_empty_input(sphere_field):
    d, g = sphere_field.query(np.zeros((0, 3)))
    assert d.shape == (0,) and g.shape == (0, 3)
    d, g = sphere_field.query(np.zeros(3))
    assert d.shape == (1,) and g.shape == (1, 3)
    assert d[0] < -0.03  # the centre of a 4 cm sphere


def test_big_models_get_a_coarser_grid():
    mesh = trimesh.creation.box(extents=(0.5, 0.5, 0.5))
    voxel = grid_voxel(mesh.vertices, 0.003, 0.02, max_points=20_000)
    assert voxel > 0.003
    field = build_sdf(model_from(mesh, "big_box"), voxel=0.003, padding=0.02, max_points=20_000)
    assert field.voxel == voxel
    assert np.prod(field.shape) <= 20_000


def test_cache_round_trip_and_no_rebuild(tmp_path, monkeypatch):
    model = model_from(MESHES["cylinder"](), "cylinder")
    built = []
    real_build = sdf_module.build_sdf

    def counting_build(*args, **kwargs):
        built.append(1)
        return real_build(*args, **kwargs)

    monkeypatch.setattr(sdf_module, "build_sdf", counting_build)
    first = cached_sdf(model, cache_dir=tmp_path, voxel=VOXEL, padding=PADDING)
    path = sdf_path(tmp_path, model, VOXEL, PADDING)
    assert path.exists() and path.parent.name == "sdf" and model.short_hash in path.name
    assert len(built) == 1
    second = cached_sdf(model, cache_dir=tmp_path, voxel=VOXEL, padding=PADDING)
    assert len(built) == 1  # loaded, not rebuilt
    np.testing.assert_array_equal(second.values, first.values)
    np.testing.assert_array_equal(second.origin, first.origin)
    assert second.voxel == first.voxel and second.model_hash == model.content_hash

    # Other settings are another entry.
    cached_sdf(model, cache_dir=tmp_path, voxel=2 * VOXEL, padding=PADDING)
    assert len(built) == 2 and sdf_path(tmp_path, model, 2 * VOXEL, PADDING) != path

    # A damaged file is rebuilt and replaced.
    path.write_bytes(path.read_bytes()[:100])
    third = cached_sdf(model, cache_dir=tmp_path, voxel=VOXEL, padding=PADDING)
    assert len(built) == 3
    np.testing.assert_array_equal(third.values, first.values)
    cached_sdf(model, cache_dir=tmp_path, voxel=VOXEL, padding=PADDING)
    assert len(built) == 3
    assert not [p for p in path.parent.iterdir() if p.name.startswith(".")]  # no temporary files left
