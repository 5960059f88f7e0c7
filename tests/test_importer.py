"""Importing real models: formats that must work, and bad inputs that must fail cleanly."""

from __future__ import annotations

import json
import subprocess
import sys

import numpy as np
import pytest
import trimesh
from meshes import checker_texture, textured_box
from PIL import Image

from selfpose.objects.catalog import Catalog, CatalogError
from selfpose.objects.importer import ImportProblem, import_model
from selfpose.objects.model import Symmetry


def write_textured_obj(folder, name="box", scale=1.0, texture_name="tex.png"):
    """OBJ + MTL + PNG written by hand, as exporters do. Returns the OBJ path."""
    v, f, uv = textured_box()
    v = v * scale
    folder.mkdir(parents=True, exist_ok=True)
    Image.fromarray(checker_texture()).save(folder / texture_name)
    (folder / f"{name}.mtl").write_text(f"newmtl mat\nKd 1 1 1\nmap_Kd {texture_name}\n")
    lines = [f"mtllib {name}.mtl", "usemtl mat"]
    lines += [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    lines += [f"vt {s:.6f} {t:.6f}" for s, t in uv]
    lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in f]
    path = folder / f"{name}.obj"
    path.write_text("\n".join(lines) + "\n")
    return path


def write_coloured_ply(path, colour=(30, 200, 60), scale=1.0):
    mesh = trimesh.creation.icosphere(subdivisions=2, radius=0.04 * scale)
    mesh.visual.vertex_colors = np.tile([*colour, 255], (len(mesh.vertices), 1)).astype(np.uint8)
    mesh.export(path)
    return path


def test_textured_obj_imports_with_texture_and_true_size(tmp_path):
    result = import_model(write_textured_obj(tmp_path / "box"), name="my_box")
    m = result.model
    assert m.name == "my_box"
    assert m.uv is not None and m.catalog.texture is not None
    assert m.catalog.texture.shape == (64, 64, 3)
    np.testing.assert_allclose(np.sort(m.extents), np.sort([0.1, 0.06, 0.04]), atol=1e-6)
    assert m.is_watertight() and not result.warnings
    assert m.symmetry is Symmetry.NONE
    # Mass estimated from the volume at the default density, and said so.
    assert m.mass == pytest.approx(0.1 * 0.06 * 0.04 * 600, rel=1e-3)
    assert any("estimated" in n for n in m.notes)


def test_vertex_coloured_ply_imports(tmp_path):
    m = import_model(write_coloured_ply(tmp_path / "ball.ply")).model
    assert m.name == "ball"
    assert m.uv is None and m.catalog.vertex_colors is not None
    assert tuple(np.median(m.catalog.vertex_colors, axis=0)) == (30, 200, 60)


def test_ycb_google_16k_layout(tmp_path):
    folder = tmp_path / "077_test_box" / "google_16k"
    obj = write_textured_obj(folder, name="textured", texture_name="texture_map.png")
    assert obj.name == "textured.obj"
    m = import_model(tmp_path / "077_test_box").model
    assert m.name == "077_test_box"
    assert m.catalog.texture is not None
    assert "ycb-google_16k" in m.source


def test_bop_models_layout_in_millimetres_with_symmetry(tmp_path):
    models = tmp_path / "tless" / "models"
    models.mkdir(parents=True)
    write_coloured_ply(models / "obj_000003.ply", scale=1000.0)  # BOP stores millimetres
    info = {"3": {"diameter": 80.0, "symmetries_continuous": [{"axis": [0, 0, 1], "offset": [0, 0, 0]}]}}
    (models / "models_info.json").write_text(json.dumps(info))
    m = import_model(models, obj_id=3).model
    assert m.name == "tless_obj_000003"
    assert m.symmetry is Symmetry.AXIAL
    assert m.extents.max() == pytest.approx(0.08, rel=0.02)  # metres now
    # The same object addressed by its file, with the id read from the name.
    assert import_model(models / "obj_000003.ply").model.content_hash == m.content_hash


def test_imported_object_lands_in_catalog_and_renders(tmp_path):
    from selfpose.geometry import intrinsics, make_transform
    from selfpose.render.renderer import Renderer

    catalog = Catalog(tmp_path / "cache")
    model = import_model(write_textured_obj(tmp_path / "box")).model
    catalog.add(model)
    again = Catalog(tmp_path / "cache")
    assert "box" in again.imported_names()
    loaded = again.get("box")
    assert loaded.content_hash == model.content_hash
    K = intrinsics(200, 200, 63.5, 63.5)
    with Renderer() as renderer:
        out = renderer.render(K, (128, 128), [(loaded, make_transform(np.eye(3), [0, 0, 0.5]))])
    assert out.mask.sum() > 500
    colours = out.rgb[out.mask > 0].reshape(-1, 3).astype(float)
    # The checkerboard's red and blue both show.
    assert (colours[:, 0] > colours[:, 2] + 50).mean() > 0.2
    assert (colours[:, 2] > colours[:, 0] + 50).mean() > 0.2


def test_missing_file(tmp_path):
    with pytest.raises(ImportProblem, match="no such file"):
        import_model(tmp_path / "nothing.obj")


def test_mesh_without_faces(tmp_path):
    path = tmp_path / "cloud.ply"
    trimesh.PointCloud(np.random.default_rng(0).normal(size=(50, 3)) * 0.05).export(path)
    with pytest.raises(ImportProblem, match="no faces"):
        import_model(path)


def test_texture_that_does_not_load(tmp_path):
    obj = write_textured_obj(tmp_path / "bad")
    (obj.parent / "tex.png").write_bytes(b"\x89PNG\r\n\x1a\n this is not an image")
    with pytest.raises(ImportProblem, match="does not load"):
        import_model(obj)


def test_a_texture_that_is_absent_imports_the_shape_with_a_one_line_warning(tmp_path):
    """8 of 10 real YCB scans a user tried name a texture that is not there: the geometry comes in, a plain albedo for its look."""
    obj = write_textured_obj(tmp_path / "gone")
    (obj.parent / "tex.png").unlink()
    result = import_model(obj)
    m = result.model
    assert [w for w in result.warnings if "tex.png, which does not exist" in w and "selfpose learn" in w]
    assert m.catalog.texture is None and m.catalog.vertex_colors is not None and m.physical.texture is None
    np.testing.assert_allclose(np.sort(m.extents), np.sort([0.1, 0.06, 0.04]), atol=1e-6)
    (obj.parent / "box.mtl").unlink()  # the material file gone too
    assert import_model(obj).model.catalog.vertex_colors is not None


def test_untextured_import_learns_from_a_plain_look_while_the_world_shows_the_texture(tmp_path, renderer):
    from selfpose.geometry import intrinsics, make_transform
    from selfpose.rotations import rot_x

    obj = write_textured_obj(tmp_path / "scan")
    result = import_model(obj, untextured=True)
    m = result.model
    assert any("imported untextured" in w for w in result.warnings) and any("untextured" in n for n in m.notes)
    assert m.catalog.texture is None and (m.catalog.vertex_colors == 160).all()  # MTL's default white says nothing: neutral grey
    assert m.physical.texture is not None and m.uv is not None  # the world shows the object as it is
    K, T = intrinsics(200, 200, 79.5, 59.5), make_transform(rot_x(0.5), [0, 0, 0.4])
    plain = renderer.render(K, (160, 120), [(m, T)], material="catalog")
    real = renderer.render(K, (160, 120), [(m, T)], material="physical")
    on = plain.mask > 0
    assert on.sum() > 500 and (plain.mask == real.mask).all()
    assert real.rgb[on].std(0).mean() > 3 * plain.rgb[on].std(0).mean()  # the checker texture against flat shading
    bad = write_textured_obj(tmp_path / "bad")
    (bad.parent / "tex.png").write_bytes(b"not an image")
    with pytest.raises(ImportProblem, match="--untextured"):
        import_model(bad)
    assert import_model(bad, untextured=True).model.catalog.texture is None


def test_plainly_wrong_units_suggest_a_scale(tmp_path):
    # A mug modelled in millimetres but read as metres: 80 m across.
    obj = write_textured_obj(tmp_path / "huge", scale=1000.0)
    with pytest.raises(ImportProblem, match=r"--scale 0\.001"):
        import_model(obj)
    # A 300 m object gets an error too, even where no unit fits.
    with pytest.raises(ImportProblem, match="too big"):
        import_model(write_textured_obj(tmp_path / "vast", scale=3000.0 / 0.1))
    # With the suggested scale it imports.
    assert import_model(obj, scale=0.001).model.extents.max() == pytest.approx(0.1)


def test_non_watertight_mesh_warns_and_says_what_is_approximate(tmp_path):
    v, f, uv = textured_box()
    mesh = trimesh.Trimesh(v, f[:-2], process=False)  # one face of the box missing
    path = tmp_path / "open.ply"
    mesh.export(path)
    result = import_model(path)
    assert any("not watertight" in w and "SDF" in w for w in result.warnings)
    assert any("not watertight" in n for n in result.model.notes)


def test_failed_add_leaves_catalog_untouched(tmp_path):
    catalog = Catalog(tmp_path / "cache")
    catalog.add(import_model(write_textured_obj(tmp_path / "box")).model)
    before = sorted(p.name for p in catalog.root.rglob("*"))
    with pytest.raises(CatalogError, match="already exists"):
        catalog.add(import_model(write_textured_obj(tmp_path / "box2"), name="box").model)
    with pytest.raises(CatalogError, match="built-in"):
        catalog.add(import_model(write_textured_obj(tmp_path / "b3"), name="mug").model)
    assert sorted(p.name for p in catalog.root.rglob("*")) == before


def test_cli_add_bad_input_is_one_line_and_writes_nothing(tmp_path):
    cache = tmp_path / "cache"
    obj = write_textured_obj(tmp_path / "huge", scale=1000.0)
    proc = subprocess.run(
        [sys.executable, "-m", "selfpose", "objects", "add", str(obj), "--name", "huge", "--cache", str(cache)],
        capture_output=True,
        text=True,
    )
    assert proc.returncode == 1
    lines = [line for line in proc.stderr.splitlines() if line.strip()]
    assert len(lines) == 1 and lines[0].startswith("error:") and "--scale 0.001" in lines[0]
    assert not (cache / "objects" / "huge").exists()


def test_glb_with_a_base_colour_texture_imports(tmp_path):
    v, f, uv = textured_box()
    mesh = trimesh.Trimesh(v, f, process=False)
    mesh.visual = trimesh.visual.TextureVisuals(uv=uv, image=Image.fromarray(checker_texture()))
    path = tmp_path / "box.glb"
    mesh.export(path)
    m = import_model(path).model
    assert m.catalog.texture is not None and m.catalog.texture.shape[:2] == (64, 64)
    np.testing.assert_allclose(np.sort(m.extents), np.sort([0.1, 0.06, 0.04]), atol=1e-6)


def test_cli_add_registers_the_newest_set_again_with_the_object(tmp_path, monkeypatch):
    """`objects add` with its training: the new object joins the profile's newest set (the training itself replaced by a recorder)."""
    from typer.testing import CliRunner

    import selfpose.train.perception as perception
    from selfpose.cli import app
    from selfpose.train.registry import ModelSet

    parent = ModelSet("quick-r1", "quick", "/s.pt", {"mug": "/m.pt"}, 10.0)
    calls = []

    def add(p, model, profile, cache_dir=None, **_):
        calls.append((p.name, model.name, profile.name))
        return ModelSet("quick-r1+my_box", "quick", "/s.pt", {"mug": "/m.pt", model.name: "/b.pt"}, 10.0, parent="quick-r1", unsegmented=[model.name])

    monkeypatch.setattr(perception, "resolve_set", lambda *a, **k: parent)
    monkeypatch.setattr(perception, "add_object", add)
    obj = write_textured_obj(tmp_path / "box")
    (obj.parent / "tex.png").unlink()  # a scan without its texture
    result = CliRunner().invoke(app, ["objects", "add", str(obj), "--name", "my_box", "--cache", str(tmp_path / "cache")])
    assert result.exit_code == 0, result.output
    assert calls == [("quick-r1", "my_box", "quick")]
    assert "registered model set quick-r1+my_box" in result.output and "selfpose learn my_box" in result.output
    assert "tex.png, which does not exist" in result.output  # the warning, one line
