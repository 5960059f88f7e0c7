"""The BOP dataset writer and readers: round trips, gt_info against a constructed occlusion, atomic and resumable writes.

BOP-toolkit compatibility is checked without the toolkit (it is not a
dependency): ``test_files_read_as_the_bop_toolkit_reads_them`` parses the files
with the rules of bop_toolkit_lib's loaders as read in its source —
``inout.load_json(keys_to_int=True)`` (keys are decimal strings of ints),
``load_scene_gt``/``load_scene_camera`` (``cam_R_*`` reshaped (3, 3) row-major,
``cam_t_*`` (3, 1) in mm), ``load_depth`` × ``depth_scale`` (mm), ``load_ply``
(binary little-endian, float/uchar vertex properties, ``list uchar int
vertex_indices``) and ``models_info`` (mm, flattened 4×4 symmetries). The gt_info
rules (distance images, bop19 visibility with δ = 15 mm, ``calc_2d_bbox``) are
those of ``scripts/calc_gt_info.py``, ``scripts/calc_gt_masks.py`` and
``visibility.py``, checked here on hand-made depth images.
"""

from __future__ import annotations

import dataclasses
import errno
import json
import re
from pathlib import Path

import cv2
import numpy as np
import pytest
from PIL import Image

from selfpose.data import bop, bop_writer
from selfpose.data.bop import DatasetError
from selfpose.data.bop_gt_info import VISIBILITY_DELTA_MM, distance_image, label_gt_info
from selfpose.data.bop_models import symmetry_transforms
from selfpose.data.bop_sheet import contact_sheet
from selfpose.data.bop_writer import BopWriter
from selfpose.geometry import intrinsics, look_at, make_transform
from selfpose.objects.catalog import Catalog
from selfpose.objects.model import Symmetry
from selfpose.rotations import axis_angle

W, H = 160, 120
K = intrinsics(150.0, 152.0, 79.3, 60.1)
DEPTH_SCALE_MM = 0.1
FRONT, BACK = "foam_brick", "tomato_soup_can"
T_BASE_CAM = look_at([0.5, 0.1, 0.6], [0.45, 0.0, 0.0], up=(1.0, 0.0, 0.0))  # a wrist camera over the table
TABLE_M = 0.8  # measured depth where no object is


def poses(image: int) -> list[tuple[str, np.ndarray]]:
    """Labels of image 0 (the brick in front of the can, overlapping) and image 1 (apart)."""
    if image == 0:
        return [(FRONT, make_transform(axis_angle([1.0, 2.0, 0.5], 0.7), [-0.012, 0.0, 0.40])),
                (BACK, make_transform(axis_angle([0.0, 1.0, 0.0], 0.3), [0.02, 0.006, 0.55]))]
    return [(FRONT, make_transform(axis_angle([0.3, -1.0, 0.2], 1.9), [-0.06, -0.02, 0.45])),
            (BACK, make_transform(axis_angle([1.0, 0.0, 0.0], -0.4), [0.06, 0.03, 0.50]))]


@pytest.fixture(scope="module")
def models(cache):
    catalog = Catalog(cache)
    return {FRONT: catalog.get(FRONT), BACK: catalog.get(BACK)}


def frame(renderer, models, image: int, holes: bool = True):
    """(rgb, measured depth metres, labels): the scene rendered with both objects, the table behind, a hole in the front object's depth."""
    labels = poses(image)
    out = renderer.render(K, (W, H), [(models[n], T) for n, T in labels])
    depth = np.where(out.depth > 0, out.depth, TABLE_M).astype(np.float32)
    if holes:
        vs, us = np.nonzero(out.mask == 1)
        depth[vs[:5], us[:5]] = 0.0  # missing measurements on the front object
    return out.rgb, depth, labels


def write_scene(writer: BopWriter, renderer, models, images=(0, 1)) -> Path:
    with writer.begin_scene() as scene:
        for i in images:
            rgb, depth, labels = frame(renderer, models, i)
            scene.add_image(rgb, depth, K, T_BASE_CAM, labels)
    return scene.final_dir


@pytest.fixture
def dataset(tmp_path, renderer, models):
    writer = BopWriter(tmp_path / "ds", models, renderer=renderer, depth_scale_mm=DEPTH_SCALE_MM)
    return writer, write_scene(writer, renderer, models)


# -- round trip ----------------------------------------------------------------------------------

def test_a_scene_reads_back_as_written(dataset, renderer, models):
    writer, scene = dataset
    assert scene == writer.root / "train" / "000000" and writer.completed_scenes() == [0]
    gt, cams = bop.read_scene_gt(scene), bop.read_scene_camera(scene)
    assert list(gt) == [0, 1] and list(cams) == [0, 1]
    ids = bop.read_object_ids(writer.root)
    assert ids == writer.obj_ids == {FRONT: 1, BACK: 2}
    for i in (0, 1):
        rgb, depth, labels = frame(renderer, models, i)
        assert [g["obj_id"] for g in gt[i]] == [ids[n] for n, _ in labels]
        for g, (_, T) in zip(gt[i], labels):
            assert np.abs(g["T_cam_obj"] - T).max() < 1e-9  # mm on disk, metres back
        assert np.array_equal(cams[i]["K"], K) and cams[i]["depth_scale"] == DEPTH_SCALE_MM
        assert np.abs(cams[i]["T_world_cam"] - T_BASE_CAM).max() < 1e-9
        rgb2, depth2, K2 = bop.read_image(scene, i)
        assert np.array_equal(rgb2, rgb) and np.array_equal(K2, K)
        assert np.array_equal(depth2 > 0, depth > 0)
        assert np.abs(depth2 - depth).max() <= DEPTH_SCALE_MM / 2000 + 1e-6  # half a depth unit, metres
        scene_mask = renderer.render(K, (W, H), [(models[n], T) for n, T in labels]).mask
        for k, (name, T) in enumerate(labels):
            alone = renderer.render(K, (W, H), [(models[name], T)]).depth > 0
            assert alone.sum() > 100
            assert np.array_equal(bop.read_mask(scene, i, k), alone)
            # the objects lie far more than δ apart in depth: visible = where the label is the front surface
            assert np.array_equal(bop.read_mask(scene, i, k, visible=True), scene_mask == k + 1)


def test_gt_info_of_an_occlusion(dataset, renderer, models):
    writer, scene = dataset
    info = bop.read_scene_gt_info(scene)[0]
    front, back = info
    _, _, labels = frame(renderer, models, 0)
    alone = [renderer.render(K, (W, H), [(models[n], T)]).depth > 0 for n, T in labels]
    scene_mask = renderer.render(K, (W, H), [(models[n], T) for n, T in labels]).mask
    assert front["visib_fract"] == 1.0 and front["px_count_visib"] == front["px_count_all"] == alone[0].sum()
    assert front["px_count_valid"] == front["px_count_all"] - 5  # the holes count as visible, not as valid
    assert 0.1 < back["visib_fract"] < 0.95
    assert back["px_count_all"] == alone[1].sum() and back["px_count_valid"] == back["px_count_all"]
    assert back["px_count_visib"] == (scene_mask == 2).sum()
    assert back["visib_fract"] == pytest.approx(back["px_count_visib"] / back["px_count_all"])
    vs, us = np.nonzero(alone[1])
    assert back["bbox_obj"] == [us.min(), vs.min(), us.max() - us.min(), vs.max() - vs.min()]
    vs, us = np.nonzero(scene_mask == 2)
    assert back["bbox_visib"] == [us.min(), vs.min(), us.max() - us.min(), vs.max() - vs.min()]
    assert bop.read_scene_gt_info(scene)[1][1]["visib_fract"] == 1.0  # apart in image 1


def test_a_label_outside_the_image_counts_its_whole_silhouette(tmp_path, renderer, models):
    writer = BopWriter(tmp_path / "ds", models, renderer=renderer)
    rgb, depth, labels = frame(renderer, models, 1, holes=False)
    T_half_out = make_transform(np.eye(3), [-0.244, 0.0, 0.45])  # centre 2 px left of the image: partly inside
    T_out = make_transform(np.eye(3), [0.5, 0.0, 0.45])  # far right of the image
    with writer.begin_scene() as s:
        s.add_image(rgb, depth, K, T_BASE_CAM, [(FRONT, T_half_out), (FRONT, T_out)])
    half, out = bop.read_scene_gt_info(s.final_dir)[0]
    inside = bop.read_mask(s.final_dir, 0, 0)
    wide_K = K.copy()
    wide_K[0, 2] += W
    whole = renderer.render(wide_K, (2 * W, H), [(models[FRONT], T_half_out)]).depth > 0
    assert 0 < inside.sum() < whole.sum() == half["px_count_all"]
    assert half["bbox_obj"][0] < 0 and half["bbox_obj"][0] == np.nonzero(whole)[1].min() - W
    assert half["visib_fract"] == pytest.approx(inside.sum() / whole.sum())
    assert out["px_count_all"] > 100 and out["px_count_visib"] == out["px_count_valid"] == 0
    assert out["visib_fract"] == 0.0 and out["bbox_obj"] == out["bbox_visib"] == [-1, -1, -1, -1]
    assert not bop.read_mask(s.final_dir, 0, 1).any()


def test_visibility_follows_bop19_on_distance_images():
    K1 = intrinsics(100.0, 100.0, 0.0, 0.0)  # pixel (0, 0) is on the optical axis: distance = depth there
    model = np.zeros((1, 6))
    model[0, 2:5] = 1000.0  # canvas columns 2..4; the image (3 wide) starts at column 2
    measured = np.array([[1000.0 - VISIBILITY_DELTA_MM, 1000.0 - VISIBILITY_DELTA_MM - 1.0, 0.0]])
    # distance grows off-axis: at pixel 1 the same depths give distances 1.00005× larger
    assert distance_image(measured, K1)[0, 1] == pytest.approx(np.hypot(984.0, 9.84))
    info = label_gt_info(model, measured, K1, origin=(2, 0))
    assert info.mask.tolist() == [[True, True, True]]
    assert info.mask_visib.tolist() == [[True, False, True]]  # within δ; 1 mm past δ; no measurement
    r = info.record
    assert (r["px_count_all"], r["px_count_valid"], r["px_count_visib"]) == (3, 2, 2)
    assert r["visib_fract"] == pytest.approx(2 / 3) and r["bbox_visib"] == [0, 0, 2, 0] and r["bbox_obj"] == [0, 0, 2, 0]
    wider = np.zeros((1, 6))
    wider[0, :5] = 1000.0  # two more columns left of the image
    r = label_gt_info(wider, measured, K1, origin=(2, 0)).record
    assert r["px_count_all"] == 5 and r["bbox_obj"] == [-2, 0, 4, 0] and r["visib_fract"] == pytest.approx(2 / 5)


# -- atomic, resumable ---------------------------------------------------------------------------

def test_an_exception_aborts_the_scene(dataset, renderer, models):
    writer, _ = dataset
    rgb, depth, labels = frame(renderer, models, 0)
    with pytest.raises(RuntimeError, match="robot stopped"):
        with writer.begin_scene() as scene:
            scene.add_image(rgb, depth, K, T_BASE_CAM, labels)
            assert scene.tmp_dir.is_dir() and scene.tmp_dir.name == ".000001.partial"
            raise RuntimeError("robot stopped")
    assert sorted(p.name for p in writer.split_dir.iterdir()) == ["000000"]
    assert writer.completed_scenes() == [0] and writer.next_scene_id() == 1
    with pytest.raises(DatasetError, match="aborted"):
        scene.add_image(rgb, depth, K, T_BASE_CAM, labels)


def test_a_new_writer_resumes_with_the_same_ids(dataset, renderer, models, cache):
    writer, _ = dataset
    rgb, depth, labels = frame(renderer, models, 0)
    killed = writer.begin_scene()
    killed.add_image(rgb, depth, K, T_BASE_CAM, labels)  # never finished: as if the process died here
    assert killed.tmp_dir.is_dir()
    bowl = Catalog(cache).get("bowl")
    again = BopWriter(writer.root, {"bowl": bowl, BACK: models[BACK], FRONT: models[FRONT]}, renderer=renderer)
    assert again.obj_ids == {FRONT: 1, BACK: 2, "bowl": 3}
    assert not killed.tmp_dir.exists() and again.completed_scenes() == [0] and again.next_scene_id() == 1
    write_scene(again, renderer, models, images=(1,))
    assert again.completed_scenes() == [0, 1]
    assert bop.read_scene_gt(writer.split_dir / "000001")[0][1]["obj_id"] == 2
    stats = bop.dataset_stats(writer.root)
    assert (stats.scenes, stats.images, stats.instances) == (2, 3, 6)
    assert stats.instances_per_object == {"bowl": 0, FRONT: 3, BACK: 3}
    info = bop.read_models_info(writer.root)[3]
    assert len(info.symmetries_continuous) == 1 and np.allclose(info.symmetries_continuous[0][0], [0, 0, 1])
    with pytest.raises(DatasetError, match="finished already"):
        again.begin_scene(0)


def test_refuses_what_is_not_its_dataset(tmp_path, dataset, renderer, models):
    writer, _ = dataset
    other = tmp_path / "photos"
    other.mkdir()
    (other / "cat.jpg").write_bytes(b"")
    with pytest.raises(DatasetError, match="not a selfpose BOP dataset"):
        BopWriter(other, models)
    changed = dataclasses.replace(models[FRONT], mass=2 * models[FRONT].mass)
    with pytest.raises(DatasetError, match=r"foam_brick.*another model"):
        BopWriter(writer.root, {FRONT: changed})
    (writer.root / "models" / "obj_000002.ply").unlink()
    with pytest.raises(DatasetError, match=r"obj_id 2.*no model"):
        BopWriter(writer.root, models)
    with pytest.raises(DatasetError, match="is not a BOP dataset"):
        bop.dataset_stats(other)


def test_another_image_size_is_refused(dataset, renderer, models):
    writer, _ = dataset
    rgb, depth, labels = frame(renderer, models, 0)
    with writer.begin_scene() as scene, pytest.raises(DatasetError, match="160×120 images"):
        scene.add_image(rgb[:-1], depth[:-1], K, T_BASE_CAM, labels)
    scene = writer.begin_scene()
    with pytest.raises(ValueError, match="no model"):
        scene.add_image(rgb, depth, K, T_BASE_CAM, [("mug", np.eye(4))])
    assert scene.is_open and scene.image_count == 0  # a bad argument writes nothing and keeps the scene
    with pytest.raises(DatasetError, match=r"scene 1 .* still open"):
        writer.begin_scene()
    scene.abort()
    assert writer.begin_scene().scene_id == 1


def test_depth_is_stored_in_units_of_depth_scale():
    depth = np.array([[0.0, 0.5, 0.123456, 6.5535, 6.6, np.nan, -0.2]])
    assert bop_writer.depth_units(depth, 0.1).tolist() == [[0, 5000, 1235, 65535, 0, 0, 0]]  # beyond range: missing, not clipped


@pytest.mark.parametrize("fail_at", ["add_image", "finish"])
def test_a_full_disk_removes_the_unfinished_scene(dataset, renderer, models, monkeypatch, fail_at):
    writer, _ = dataset
    rgb, depth, labels = frame(renderer, models, 0)
    scene = writer.begin_scene()
    if fail_at == "finish":
        scene.add_image(rgb, depth, K, T_BASE_CAM, labels)
    real = bop_writer.atomic_write_bytes
    calls = []

    def fill_up(path, data):
        calls.append(path)
        if len(calls) == 2:
            raise OSError(errno.ENOSPC, "No space left on device", str(path))
        real(path, data)

    monkeypatch.setattr(bop_writer, "atomic_write_bytes", fill_up)
    with pytest.raises(DatasetError, match=r"disk full .* scene 1 .*removed"):
        scene.add_image(rgb, depth, K, T_BASE_CAM, labels) if fail_at == "add_image" else scene.finish()
    assert not scene.tmp_dir.exists() and writer.completed_scenes() == [0]


# -- the format ----------------------------------------------------------------------------------

def _bop_load_json(path: Path) -> dict:
    """bop_toolkit's ``inout.load_json(path, keys_to_int=True)``: digit keys become ints at every level."""
    return json.loads(path.read_text(), object_hook=lambda d: {int(k) if k.lstrip("-").isdigit() else k: v for k, v in d.items()})


def _read_ply(path: Path) -> tuple[list[str], np.ndarray, np.ndarray]:
    """(header lines, vertex records, faces (F, 3)) of a binary PLY with the property types bop_toolkit's ``load_ply`` knows."""
    raw = path.read_bytes()
    head, body = raw.split(b"end_header\n", 1)
    header = head.decode("ascii").splitlines()
    assert header[:2] == ["ply", "format binary_little_endian 1.0"]
    types = {"float": "<f4", "uchar": "u1", "int": "<i4"}
    props = [(line.split()[2], types[line.split()[1]]) for line in header if line.startswith("property ") and not line.startswith("property list")]
    n_vertex = int(next(line for line in header if line.startswith("element vertex")).split()[-1])
    n_face = int(next(line for line in header if line.startswith("element face")).split()[-1])
    assert "property list uchar int vertex_indices" in header
    vertex = np.frombuffer(body, dtype=props, count=n_vertex)
    face = np.frombuffer(body, dtype=[("n", "u1"), ("i", "<i4", (3,))], count=n_face, offset=vertex.nbytes)
    assert (face["n"] == 3).all()
    return header, vertex, face["i"]


def test_files_read_as_the_bop_toolkit_reads_them(dataset, renderer, models):
    writer, scene = dataset
    root = writer.root
    cam = json.loads((root / "camera.json").read_text())
    assert cam == {"cx": K[0, 2], "cy": K[1, 2], "fx": K[0, 0], "fy": K[1, 1], "width": W, "height": H, "depth_scale": DEPTH_SCALE_MM}

    raw = json.loads((scene / "scene_gt.json").read_text())
    assert list(raw) == ["0", "1"]  # stringified image ids
    scene_gt, scene_camera, gt_info = (_bop_load_json(scene / f) for f in ("scene_gt.json", "scene_camera.json", "scene_gt_info.json"))
    assert list(scene_gt) == list(scene_camera) == list(gt_info) == [0, 1]
    _, _, labels = frame(renderer, models, 0)
    for gt, (name, T) in zip(scene_gt[0], labels):
        assert gt["obj_id"] == writer.obj_ids[name]
        assert np.array_equal(np.array(gt["cam_R_m2c"]).reshape(3, 3), T[:3, :3])  # row-major
        assert np.allclose(np.array(gt["cam_t_m2c"]).reshape(3, 1)[:, 0], T[:3, 3] * 1000.0)  # millimetres
    c = scene_camera[0]
    assert np.array_equal(np.array(c["cam_K"]).reshape(3, 3), K) and c["depth_scale"] == DEPTH_SCALE_MM
    R_w2c, t_w2c = np.array(c["cam_R_w2c"]).reshape(3, 3), np.array(c["cam_t_w2c"])
    base_origin_in_cam = R_w2c @ np.zeros(3) + t_w2c
    assert np.allclose(base_origin_in_cam / 1000.0, (np.linalg.inv(T_BASE_CAM) @ [0, 0, 0, 1])[:3])
    assert set(gt_info[0][1]) == {"bbox_obj", "bbox_visib", "px_count_all", "px_count_valid", "px_count_visib", "visib_fract"}

    with Image.open(scene / "depth" / "000000.png") as im:
        assert im.mode.startswith("I;16") and im.size == (W, H)
        depth_mm = np.asarray(im).astype(np.float32) * c["depth_scale"]  # load_depth × depth_scale
    _, depth, _ = frame(renderer, models, 0)
    assert np.abs(depth_mm - depth * 1000.0).max() <= DEPTH_SCALE_MM / 2 + 1e-3
    with Image.open(scene / "mask_visib" / "000000_000001.png") as im:
        assert im.mode == "L" and set(np.unique(np.asarray(im))) == {0, 255}
    names = sorted(p.name for p in (scene / "mask").iterdir())
    assert names == ["000000_000000.png", "000000_000001.png", "000001_000000.png", "000001_000001.png"]
    assert all(re.fullmatch(r"\d{6}\.png", p.name) for d in ("rgb", "depth") for p in (scene / d).iterdir())

    models_info = _bop_load_json(root / "models" / "models_info.json")
    assert sorted(models_info) == [1, 2]
    for name, obj_id in writer.obj_ids.items():
        model, entry = models[name], models_info[obj_id]
        header, vertex, faces = _read_ply(root / "models" / f"obj_{obj_id:06d}.ply")
        xyz = np.stack([vertex["x"], vertex["y"], vertex["z"]], axis=1)
        assert np.abs(xyz - model.vertices * 1000.0).max() < 1e-3 and np.array_equal(faces, model.faces)
        assert entry["diameter"] == pytest.approx(model.diameter * 1000.0)
        assert [entry[f"min_{a}"] for a in "xyz"] == pytest.approx(xyz.min(0), abs=1e-3)
        assert [entry[f"size_{a}"] for a in "xyz"] == pytest.approx(xyz.max(0) - xyz.min(0), abs=1e-3)
        if model.catalog.texture is not None:
            assert f"comment TextureFile obj_{obj_id:06d}.png" in header
            assert (root / "models" / f"obj_{obj_id:06d}.png").is_file()
            assert np.allclose(np.stack([vertex["texture_u"], vertex["texture_v"]], 1), model.uv)
    assert models[FRONT].symmetry is Symmetry.DISCRETE and models[BACK].symmetry is Symmetry.NONE
    assert "symmetries_discrete" not in models_info[2] and "symmetries_continuous" not in models_info[2]
    sym_mm = np.array(models_info[1]["symmetries_discrete"]).reshape(-1, 4, 4)
    assert len(sym_mm) >= 1 and np.allclose(sym_mm[:, 3], [0, 0, 0, 1])
    expected = symmetry_transforms(models[FRONT])[0]
    assert np.allclose(sym_mm[:, :3, :3], expected[:, :3, :3]) and np.allclose(sym_mm[:, :3, 3], expected[:, :3, 3] * 1000.0)
    # every symmetry maps the brick's bounding box onto itself (translation in mm about its centre)
    box = np.array(np.meshgrid(*[[entry_min, entry_min + size] for entry_min, size in zip(
        [models_info[1][f"min_{a}"] for a in "xyz"], [models_info[1][f"size_{a}"] for a in "xyz"])], indexing="ij")).reshape(3, -1).T
    for T in sym_mm:
        moved = box @ T[:3, :3].T + T[:3, 3]
        assert np.abs(np.sort(moved, 0) - np.sort(box, 0)).max() < 1.5  # mm: the brick is 51 × 52 × 78


def test_the_models_import_back_into_selfpose(dataset, models):
    from selfpose.objects.importer import import_model

    writer, _ = dataset
    info = bop.read_models_info(writer.root)
    for name, obj_id in writer.obj_ids.items():
        back = import_model(writer.root / "models", obj_id=obj_id).model
        assert back.symmetry is models[name].symmetry
        assert np.abs(back.extents - models[name].extents).max() < 1e-6
        assert info[obj_id].diameter == pytest.approx(models[name].diameter)
        assert np.allclose(info[obj_id].min, models[name].vertices.min(0), atol=1e-6)


def test_stats_and_contact_sheet(dataset):
    writer, _ = dataset
    stats = bop.dataset_stats(writer.root)
    assert (stats.scenes, stats.images, stats.instances) == (1, 2, 4)
    assert stats.instances_per_object == {FRONT: 2, BACK: 2}
    assert stats.mean_visib_fract[FRONT] == 1.0 and 0.5 < stats.mean_visib_fract[BACK] < 1.0
    assert bop.dataset_scenes(writer.root) == [writer.split_dir / "000000"]
    sheet = contact_sheet(writer.root, count=5, columns=3, tile_width=W)
    assert sheet.shape == (H, 2 * W, 3)  # two images in the dataset: one row of two
    plain = bop.read_image(writer.split_dir / "000000", 0)[0]
    tile = sheet[:, :W].astype(int)
    mask = bop.read_mask(writer.split_dir / "000000", 0, 0, visible=True)
    ring = mask & ~cv2.erode(mask.astype(np.uint8), np.ones((3, 3), np.uint8)).astype(bool)
    assert (np.abs(tile[ring] - [230, 25, 75]).sum(1) < 120).mean() > 0.5  # the brick's outline in its colour
    far = np.zeros_like(mask)
    far[:, :20] = True  # the table, away from labels and caption rows
    far[:15] = False
    assert np.allclose(tile[far], (plain[far] * 0.75).astype(int), atol=1)
