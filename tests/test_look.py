"""An untextured object's look learned from its labels: colours per vertex back from the images, hidden pixels left out, kept in the catalog."""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.data.bop import dataset_scenes
from selfpose.data.bop_writer import BopWriter
from selfpose.geometry import intrinsics, make_transform
from selfpose.objects.catalog import Catalog, CatalogError
from selfpose.objects.model import Material, ObjectModel, is_plain, with_look
from selfpose.rotations import rot_x, rot_z
from selfpose.train.look import LookSettings, learn_look
from selfpose.train.perception import set_models
from selfpose.train.registry import ModelSet

W, H = 200, 150
K = intrinsics(260.0, 260.0, 99.5, 74.5)
T_BASE_CAM = np.eye(4)
RED, BLUE, GREY = (200, 40, 30), (30, 60, 200), (160, 160, 160)


def _two_tone(cache) -> tuple[ObjectModel, ObjectModel]:
    """The banana's geometry, red where x > 0 and blue elsewhere (what the world shows), and the same shape in plain grey (what an untextured import knows)."""
    base = Catalog(cache).get("banana")
    truth = np.where(base.vertices[:, :1] > 0, RED, BLUE).astype(np.uint8)
    painted = Material(vertex_colors=truth)
    real = ObjectModel(name="two_tone", vertices=base.vertices, faces=base.faces, normals=base.normals, uv=None, catalog=painted, physical=painted,
                       size=base.size)
    return real, with_look(real, np.tile(np.uint8(GREY), (len(real.vertices), 1)), "plain")


def _views(k: int) -> np.ndarray:
    """The object 40 cm in front of the camera, turned about its long axis and tilted a little differently in each view."""
    return make_transform(rot_x(0.4 * (k % 3) - 0.4) @ rot_z(np.pi / 2) @ rot_x(2 * np.pi * k / 8), [0.0, 0.0, 0.40])


@pytest.fixture(scope="module")
def labelled(tmp_path_factory, cache, renderer):
    """8 labelled views of the two-tone object; in view 0 something unlabelled stands in front of its middle (white, nearer)."""
    real, plain = _two_tone(cache)
    root = tmp_path_factory.mktemp("look") / "ds"
    with BopWriter(root, {real.name: real}, renderer=renderer) as writer, writer.begin_scene() as scene:
        for k in range(8):
            T = _views(k)
            out = renderer.render(K, (W, H), [(real, T)], material="physical")
            rgb, depth = out.rgb.copy(), np.where(out.depth > 0, out.depth, 0.8).astype(np.float32)
            if k == 0:
                rgb[60:90, 90:110] = 255
                depth[60:90, 90:110] = 0.30
            scene.add_image(rgb, depth, K, T_BASE_CAM, [(real.name, T)])
    return real, plain, dataset_scenes(root)


def test_the_learned_look_gives_each_vertex_its_colour_back(labelled, renderer):
    real, plain, scenes = labelled
    assert is_plain(plain.catalog) and not is_plain(real.catalog)
    look = learn_look(plain, scenes, renderer)
    assert look.labels == 8 and look.seen > 0.6, look.about()
    error = np.abs(look.vertex_colors.astype(int) - real.catalog.vertex_colors.astype(int)).max(1)
    # lit the same way as the renderer lights the plain albedo, so the shading divides out: most vertices within a few levels
    assert np.median(error) <= 6 and np.mean(error <= 30) > 0.9, (np.median(error), np.mean(error <= 30))
    red = real.catalog.vertex_colors[:, 0] > 100
    assert (look.vertex_colors[red, 0] > look.vertex_colors[red, 2]).mean() > 0.95  # unseen ones take a seen neighbour's colour, of their own side
    assert (look.vertex_colors[~red, 2] > look.vertex_colors[~red, 0]).mean() > 0.95
    assert not (look.vertex_colors >= 250).all(1).any(), "the white thing in front of view 0 stood nearer than the label: none of its pixels may count"


def test_too_little_seen_is_refused(labelled, renderer):
    _, plain, scenes = labelled
    with pytest.raises(ValueError, match="of its surface"):
        learn_look(plain, scenes, renderer, LookSettings(min_seen=0.99))
    with pytest.raises(ValueError, match="no label"):
        learn_look(plain, scenes, renderer, LookSettings(min_visible=1.01))


def test_a_look_lives_beside_the_object_in_the_catalog_and_a_model_set_wears_it(labelled, renderer, tmp_path):
    real, plain, scenes = labelled
    catalog = Catalog(tmp_path / "cache")
    catalog.add(plain)
    look = learn_look(plain, scenes, renderer)
    look_id = catalog.add_look(plain.name, look.vertex_colors, look.about())
    worn = Catalog(tmp_path / "cache").get(plain.name, look=look_id)
    assert np.array_equal(worn.catalog.vertex_colors, look.vertex_colors) and worn.content_hash != plain.content_hash
    assert np.array_equal(worn.vertices, plain.vertices) and np.array_equal(worn.physical.vertex_colors, plain.physical.vertex_colors)
    s = ModelSet(name="s", profile="tiny", segmentation="seg.pt", autoencoders={plain.name: "ae.pt"}, codebook_step_deg=30.0)
    assert set_models(s, catalog)[plain.name].content_hash == plain.content_hash
    s.looks = {plain.name: look_id}
    assert set_models(s, catalog)[plain.name].content_hash == worn.content_hash
    with pytest.raises(CatalogError, match="missing or unreadable"):
        catalog.get(plain.name, look="000000000000")
    with pytest.raises(CatalogError, match="vertex colours"):
        catalog.add_look(plain.name, look.vertex_colors[:10])
    catalog.add(with_look(plain, look.vertex_colors, "changed"), overwrite=True)  # a changed model: its old looks are gone with it
    with pytest.raises(CatalogError):
        Catalog(tmp_path / "cache").get(plain.name, look=look_id)


def test_the_report_shows_the_looks_side_by_side(labelled, renderer):
    from selfpose.render.contact_sheet import looks_sheet

    real, plain, scenes = labelled
    learned = with_look(plain, learn_look(plain, scenes, renderer).vertex_colors, "learned")
    sheet = np.asarray(looks_sheet([("imported", plain, "catalog"), ("learned", learned, "catalog"), ("the world", real, "physical")],
                                   view_size=64, azimuths_deg=(0, 90), renderer=renderer)).astype(int)
    assert sheet.shape == (3 * 64, 110 + 2 * 64, 3)
    rows = [sheet[64 * r:64 * (r + 1), 110:] for r in range(3)]
    redness = [float((row[..., 0] - row[..., 2]).max()) for row in rows]
    assert redness[0] < 20 < redness[1] and redness[2] > 20  # grey as imported; red where the world is red once learned
