"""The built-in catalog: the 20 YCB proxies, their looks, and the on-disk cache."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from selfpose.objects import shapes as S
from selfpose.objects import ycb
from selfpose.objects.catalog import Catalog, CatalogError
from selfpose.objects.model import Symmetry

TEXTURELESS = ("pitcher_base", "wood_block", "extra_large_clamp", "foam_brick")
METALLIC = ("tuna_fish_can", "potted_meat_can", "scissors")
PRODUCT_UPDATE = ("pudding_box", "power_drill")


@pytest.fixture(scope="module")
def models():
    return {name: ycb.build_ycb_object(name) for name in ycb.YCB_NAMES}


# -- names and specs ----------------------------------------------------------------------------


def test_names_follow_table_one():
    assert ycb.YCB_NAMES[:5] == ("master_chef_can", "cracker_box", "sugar_box", "tomato_soup_can", "mustard_bottle")
    assert ycb.YCB_NAMES[-1] == "foam_brick"
    assert len(ycb.YCB_NAMES) == len(set(ycb.YCB_NAMES)) == 20
    assert Catalog.builtin_names() == list(ycb.YCB_NAMES)


def test_spec_lookup_by_short_and_folder_name():
    assert ycb.ycb_spec("025_mug") is ycb.ycb_spec("mug")
    assert ycb.ycb_spec("mug").full_name == "025_mug"
    with pytest.raises(KeyError, match="unknown YCB object 'nope'"):
        ycb.ycb_spec("nope")
    with pytest.raises(KeyError):
        ycb.build_ycb_object("nope")


def test_symmetry_classes():
    sym = {n: ycb.ycb_spec(n).symmetry for n in ycb.YCB_NAMES}
    assert sym["bowl"] is Symmetry.AXIAL
    assert {n for n, s in sym.items() if s is Symmetry.DISCRETE} == {"wood_block", "foam_brick", "extra_large_clamp"}
    assert sum(s is Symmetry.NONE for s in sym.values()) == 16


# -- geometry -----------------------------------------------------------------------------------


@pytest.mark.parametrize("name", ycb.YCB_NAMES)
def test_mesh_is_closed_with_declared_size(models, name):
    model, spec = models[name], ycb.ycb_spec(name)
    assert model.is_watertight()
    np.testing.assert_allclose(model.extents, spec.size, rtol=0.02)
    np.testing.assert_allclose(model.size, spec.size)
    # The bounding box is centred on the origin.
    centre = (model.vertices.max(0) + model.vertices.min(0)) / 2
    assert np.abs(centre).max() < 1e-4
    assert 300 < len(model.faces) < 20_000


@pytest.mark.parametrize("name", ycb.YCB_NAMES)
def test_volume_is_positive_and_plausible(models, name):
    model = models[name]
    volume = model.to_trimesh().volume
    box_volume = float(np.prod(model.extents))
    assert 0.03 * box_volume < volume < box_volume


@pytest.mark.parametrize("name", ycb.YCB_NAMES)
def test_normals_are_unit_and_outward(models, name):
    model = models[name]
    n = model.normals.astype(np.float64)
    np.testing.assert_allclose(np.linalg.norm(n, axis=1), 1.0, atol=1e-4)
    tri = model.vertices.astype(np.float64)[model.faces]
    face_n = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area2 = np.linalg.norm(face_n, axis=1)
    corner_n = n[model.faces].mean(1)
    agree = np.einsum("ij,ij->i", corner_n, face_n) > 0
    assert np.sum(area2[agree]) > 0.99 * np.sum(area2)
    # Divergence theorem with the vertex normals: ∮ n·x dA = 3 V; inward normals would give −3 V.
    centroids = tri.mean(1)
    flux = np.sum(0.5 * area2 * np.einsum("ij,ij->i", corner_n / np.linalg.norm(corner_n, axis=1, keepdims=True),
                                          centroids))
    volume = model.to_trimesh().volume
    assert 0.8 * 3 * volume < flux < 1.2 * 3 * volume


@pytest.mark.parametrize("name", ycb.YCB_NAMES)
def test_uvs_and_textures(models, name):
    model = models[name]
    assert model.uv is not None and np.isfinite(model.uv).all()
    assert model.uv.min() >= 0.0 and model.uv.max() <= 1.0
    for mat in (model.catalog, model.physical):
        assert mat.texture is not None and mat.vertex_colors is None
        h, w, _ = mat.texture.shape
        assert h <= 1024 and w <= 1024
    # Texture coordinates really spread over the texture (not all vertices on one texel).
    assert np.ptp(model.uv[:, 0]) > 0.3 and np.ptp(model.uv[:, 1]) > 0.3


@pytest.mark.parametrize("name", ycb.YCB_NAMES)
def test_diameter_is_plausible(models, name):
    model = models[name]
    assert model.extents.max() - 1e-6 <= model.diameter <= np.linalg.norm(model.extents) + 1e-6


def test_metadata(models):
    for name, model in models.items():
        spec = ycb.ycb_spec(name)
        assert model.name == name
        assert model.source == f"procedural:ycb-{spec.ycb_id}"
        assert model.mass == spec.mass
        assert model.symmetry is spec.symmetry
    assert models["bleach_cleanser"].mass == pytest.approx(1.131)


def test_content_hash_is_stable_across_builds(models):
    for name in ycb.YCB_NAMES:
        again = ycb.build_ycb_object(name)
        assert again.content_hash == models[name].content_hash, name
    assert len({m.content_hash for m in models.values()}) == 20


# -- appearance: where the world differs from the catalog ---------------------------------------


def _tex(mat) -> np.ndarray:
    return mat.texture.astype(np.float64)


@pytest.mark.parametrize("name", ycb.YCB_NAMES)
def test_catalog_and_physical_differ_exactly_where_the_paper_says(models, name):
    model = models[name]
    cat, phys = model.catalog, model.physical
    if name in TEXTURELESS:
        assert _tex(phys).reshape(-1, 3).std(0).max() < 0.5  # plain, featureless
        assert _tex(cat).reshape(-1, 3).std(0).max() > 3.0  # the scan's blotches and shading
        gap = np.abs(_tex(cat).reshape(-1, 3).mean(0) - _tex(phys).reshape(-1, 3).mean(0)).max()
        assert 1.0 < gap < 40.0  # a different tone of the same colour
        assert not phys.metallic and not cat.metallic
    elif name in METALLIC:
        assert phys.metallic and phys.specular >= 0.8 and phys.shininess >= 60
        assert not cat.metallic and cat.specular <= 0.3
        assert np.array_equal(cat.texture, phys.texture)
    elif name in PRODUCT_UPDATE:
        assert cat.texture.shape == phys.texture.shape
        assert np.abs(_tex(cat) - _tex(phys)).mean() > 20.0
        assert (cat.specular, cat.shininess, cat.metallic) == (phys.specular, phys.shininess, phys.metallic)
    else:  # including large_marker: only small in the image, not different
        assert np.array_equal(cat.texture, phys.texture)
        assert (cat.specular, cat.shininess, cat.metallic) == (phys.specular, phys.shininess, phys.metallic)
    assert ycb.ycb_spec(name).world_difference == (
        ycb.TEXTURELESS if name in TEXTURELESS else ycb.METAL_REFLECTIONS if name in METALLIC
        else ycb.PRODUCT_UPDATE if name in PRODUCT_UPDATE else ycb.SMALL_IN_IMAGE if name == "large_marker"
        else ycb.NO_DIFFERENCE
    )


def test_axially_symmetric_bowl_looks_the_same_all_round(models):
    tex = _tex(models["bowl"].catalog)
    assert np.abs(tex - tex[:, :1]).max() == 0.0  # varies with v only


def test_printed_labels_break_the_can_symmetry(models):
    # A can's shape is symmetric about z; its label is not, so a pose is recoverable from it.
    for name in ("master_chef_can", "tomato_soup_can", "tuna_fish_can"):
        tex = _tex(models[name].catalog)
        around = tex.std(axis=1).max(-1)  # per texture row: variation along u, i.e. around the axis
        assert np.mean(around > 20.0) > 0.04, name


# -- primitives ---------------------------------------------------------------------------------


def test_primitives_are_closed_with_exact_volumes():
    from shapely.geometry import Point

    box = S.box([0.1, 0.2, 0.3])
    assert S.is_closed_manifold(box) and S.signed_volume(box) == pytest.approx(0.006, rel=1e-9)
    rounded = S.box([0.1, 0.2, 0.3], radius=0.01)
    assert S.is_closed_manifold(rounded)
    np.testing.assert_allclose(rounded.extents, [0.1, 0.2, 0.3], atol=1e-12)
    cyl = S.cylinder(0.05, 0.1, segments=256)
    assert S.is_closed_manifold(cyl) and S.signed_volume(cyl) == pytest.approx(np.pi * 0.05**2 * 0.1, rel=1e-3)
    ring = Point(0, 0).buffer(0.03, 64).difference(Point(0, 0).buffer(0.02, 64))
    slab = S.extrude(ring, 0.01)
    assert S.is_closed_manifold(slab) and S.signed_volume(slab) == pytest.approx(ring.area * 0.01, rel=1e-9)
    t = np.linspace(0, np.pi, 40)
    tube = S.tube(np.stack([0.05 * np.cos(t), 0.05 * np.sin(t), 0 * t], 1), 0.01, 32)
    assert S.is_closed_manifold(tube) and S.signed_volume(tube) > 0
    joined = S.union([cyl, tube.translated([0.05, 0.0, 0.0])])
    assert S.is_closed_manifold(joined)
    assert S.signed_volume(cyl) < S.signed_volume(joined) < S.signed_volume(cyl) + S.signed_volume(tube)
    tm = trimesh.Trimesh(joined.vertices, joined.faces)
    assert tm.is_watertight and tm.volume > 0


def test_bad_profiles_are_rejected():
    with pytest.raises(ValueError, match="axis"):
        S.revolve(np.array([[0.01, 0.0], [0.02, 0.0], [0.0, 0.1]]))
    with pytest.raises(ValueError, match="clockwise"):  # top to bottom: the solid would be inside out
        S.revolve(np.array([[0.0, 0.1], [0.02, 0.1], [0.02, 0.0], [0.0, 0.0]]))


# -- the catalog cache --------------------------------------------------------------------------


def test_catalog_round_trips_through_its_cache(tmp_path, monkeypatch):
    first = Catalog(tmp_path).get("tomato_soup_can")
    assert (tmp_path / "objects" / "tomato_soup_can" / "meta.json").is_file()

    def no_rebuild(name):
        raise AssertionError("a cached object must be loaded, not rebuilt")

    monkeypatch.setattr(ycb, "build_ycb_object", no_rebuild)
    loaded = Catalog(tmp_path).get("tomato_soup_can")
    assert loaded.content_hash == first.content_hash
    np.testing.assert_array_equal(loaded.catalog.texture, first.catalog.texture)
    assert loaded.physical.metallic == first.physical.metallic
    assert loaded.symmetry is first.symmetry


def test_catalog_rebuilds_when_the_generator_changes(tmp_path, monkeypatch):
    Catalog(tmp_path).get("gelatin_box")
    calls = []
    real = ycb.build_ycb_object
    monkeypatch.setattr(ycb, "GENERATOR_VERSION", ycb.GENERATOR_VERSION + "-next")
    monkeypatch.setattr(ycb, "build_ycb_object", lambda name: calls.append(name) or real(name))
    Catalog(tmp_path).get("gelatin_box")
    assert calls == ["gelatin_box"]


def test_catalog_unknown_name_raises(tmp_path):
    with pytest.raises(CatalogError, match="unknown object 'nope'"):
        Catalog(tmp_path).get("nope")
