"""``selfpose estimate`` by its pieces: one-line errors before any heavy work, the frame readers, the files written, the overlay.

A whole ``estimate --world`` needs trained networks (minutes of training), so
it is not run here; everything it is made of is.
"""

from __future__ import annotations

import json
import math
import sys

import cv2
import numpy as np
import pytest
from PIL import Image

from selfpose.cli import app
from selfpose.cli.common import run_guarded
from selfpose.cli.estimate import results_table, write_estimate
from selfpose.data.bop import read_image, read_scene_camera
from selfpose.data.frame_files import read_frame, write_frame
from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.initialization import ObjectPose
from selfpose.evaluate.estimation import PoseErrors
from selfpose.geometry import intrinsics, make_transform, project

W, H = 320, 240
K = intrinsics(300, 300, 159.5, 119.5)


def run(monkeypatch, capsys, *args) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["selfpose", "estimate", *map(str, args)])
    with pytest.raises(SystemExit) as e:
        run_guarded(app)
    out = capsys.readouterr()
    return e.value.code or 0, out.out, out.err


def error_lines(err: str) -> list[str]:
    lines = [line.rsplit("\r", 1)[-1] for line in err.split("\n")]
    return [line for line in lines if line.strip() and "%|" not in line and not line.startswith("pybullet build")]


def tiny_frame():
    rng = np.random.default_rng(0)
    rgb = rng.integers(0, 256, (H, W, 3), dtype=np.uint8)
    depth = np.full((H, W), 0.6, np.float32)
    depth[:10] = 0.0  # no depth there
    depth[100:140, 150:170] = 0.5234
    return rgb, depth


@pytest.fixture
def frame_dir(tmp_path):
    rgb, depth = tiny_frame()
    write_frame(tmp_path / "frame", rgb, depth, K)
    return tmp_path / "frame"


@pytest.fixture
def bop_scene(tmp_path):
    scene = tmp_path / "bop" / "000001"
    (scene / "rgb").mkdir(parents=True)
    (scene / "depth").mkdir()
    (scene / "scene_camera.json").write_text(json.dumps({"0": {"cam_K": K.reshape(-1).tolist(), "depth_scale": 0.1}}))
    rgb, _ = tiny_frame()
    raw = np.full((H, W), 5000, np.uint16)  # × 0.1 mm = 500 mm
    raw[0, 0] = 0
    raw[5, 7] = 65535
    Image.fromarray(rgb).save(scene / "rgb" / "000000.png")
    Image.fromarray(raw).save(scene / "depth" / "000000.png")
    return scene


# -- bad input: one line, exit 1, nothing written -------------------------------------------------

@pytest.mark.parametrize("args, message", [
    ([], "give one source"),
    (["--world", "--frame", "{frame}"], "got --world and --frame"),
    (["--frame", "{frame}", "--object", "teapot"], "unknown object 'teapot'"),
    (["--frame", "{frame}", "--object", "mug", "--object", "mug"], "named once"),
    (["--frame", "{frame}"], "needs the objects on the table"),
    (["--frame", "{frame}", "--object", "mug", "--evaluate"], "--evaluate needs --world"),
    (["--frame", "{empty}", "--object", "mug"], "holds no rgb.png"),
    (["--frame", "{no_K}", "--object", "mug"], "holds no K.json"),
    (["--frame", "{empty}/nowhere", "--object", "mug"], "is not a folder"),
    (["--bop", "{bop}", "--object", "mug"], "--bop needs --image"),
    (["--bop", "{bop}", "--image", "7", "--object", "mug"], "has no image 7"),
    (["--bop", "{empty}", "--image", "0", "--object", "mug"], "scene_camera.json does not exist"),
    (["--world", "--object", "mug"], "--object is for --frame and --bop"),
    (["--world", "--name", "teapot"], "unknown object 'teapot'"),
    (["--world", "--objects", "0"], "--objects must be at least 1"),
    (["--world", "--evaluate", "--particles", "0"], "--particles must be at least 1"),
    (["--world", "--budget", "-1"], "--budget must be a positive"),
    (["--world", "--profile", "huge"], "unknown profile 'huge'"),
])
def test_bad_input_is_one_line_and_writes_nothing(tmp_path, frame_dir, bop_scene, monkeypatch, capsys, args, message):
    empty = tmp_path / "empty"
    empty.mkdir()
    no_K = tmp_path / "no_K"
    no_K.mkdir()
    for f in ("rgb.png", "depth.png"):
        (no_K / f).write_bytes((frame_dir / f).read_bytes())
    fill = {"frame": frame_dir, "empty": empty, "no_K": no_K, "bop": bop_scene}
    out = tmp_path / "out"
    code, stdout, err = run(monkeypatch, capsys, *[a.format(**fill) for a in args], "--out", out)
    assert code == 1
    lines = error_lines(err)
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err
    assert not out.exists()


def test_untrained_networks_are_one_line_with_the_training_command(tmp_path, frame_dir, monkeypatch, capsys):
    out = tmp_path / "out"
    code, _, err = run(monkeypatch, capsys, "--frame", frame_dir, "--object", "mug", "--out", out, "--cache", tmp_path / "cache")
    assert code == 1
    lines = error_lines(err)
    assert len(lines) == 1 and "no networks of the quick profile" in lines[0] and "selfpose train perception --profile quick" in lines[0], err
    assert not out.exists()


def test_out_must_be_a_folder(tmp_path, frame_dir, monkeypatch, capsys):
    out = tmp_path / "a_file"
    out.write_text("keep me")
    code, _, err = run(monkeypatch, capsys, "--frame", frame_dir, "--object", "mug", "--out", out)
    assert code == 1 and "is not a folder" in err
    assert out.read_text() == "keep me"


# -- frame files ---------------------------------------------------------------------------------

def test_frame_folder_round_trips_in_metres(frame_dir):
    rgb, depth = tiny_frame()
    assert np.asarray(Image.open(frame_dir / "depth.png")).max() == 600  # millimetres on disk
    rgb2, depth2, K2 = read_frame(frame_dir)
    assert np.array_equal(rgb2, rgb)
    assert depth2.dtype == np.float32 and np.abs(depth2 - depth).max() < 0.0005 + 1e-6
    assert depth2[0, 0] == 0.0 and depth2[120, 160] == pytest.approx(0.523)
    assert np.array_equal(K2, K)


@pytest.mark.parametrize("K_json", [K.tolist(), {"K": K.tolist()}, {"cam_K": K.reshape(-1).tolist()}])
def test_a_snapshot_folder_with_K_json_is_a_frame_folder(tmp_path, frame_dir, K_json):
    snap = tmp_path / "snap"
    snap.mkdir()
    (snap / "snapshot_rgb.png").write_bytes((frame_dir / "rgb.png").read_bytes())
    (snap / "snapshot_depth_mm.png").write_bytes((frame_dir / "depth.png").read_bytes())
    (snap / "snapshot_overlay.png").write_bytes((frame_dir / "rgb.png").read_bytes())  # not picked by mistake
    (snap / "K.json").write_text(json.dumps(K_json))
    rgb, depth, K2 = read_frame(snap)
    assert rgb.shape == (H, W, 3) and depth[120, 160] == pytest.approx(0.523)
    assert np.array_equal(K2, K)


def test_bop_reader_scales_depth_to_metres(bop_scene):
    cams = read_scene_camera(bop_scene)
    assert list(cams) == [0] and cams[0]["depth_scale"] == 0.1
    rgb, depth, K2 = read_image(bop_scene, 0)
    assert np.array_equal(rgb, tiny_frame()[0])
    assert np.array_equal(K2, K)
    assert depth.dtype == np.float32 and depth.shape == (H, W)
    assert depth[100, 100] == pytest.approx(0.5)  # 5000 × 0.1 mm
    assert depth[0, 0] == 0.0
    assert depth[5, 7] == pytest.approx(6.5535)  # the largest stored value, still metres


# -- the results ---------------------------------------------------------------------------------

def hand_results():
    T = make_transform(np.eye(3), [0.02, 0.01, 0.6])
    ok = ObjectPose("cracker_box", T, Verdict(True, 0.91, 0.004, 500), attempts=1, method="detection",
                    times={"segmentation": 0.1, "filter": 1.0, "refinement": 0.5, "evaluation": 0.2})
    bad = ObjectPose("mug", None, Verdict.failed("not segmented: no pixel of its class to compare with"), attempts=2, method="global")
    return ok, bad


def test_poses_json_is_strict_json_in_metres_and_the_frame_can_be_read_again(tmp_path):
    ok, bad = hand_results()
    rgb, depth = tiny_frame()
    errors = {"cracker_box": PoseErrors(0.012, 0.006, 3.5, 0.004), "mug": PoseErrors.missing()}
    paths = write_estimate(tmp_path / "out", "quick", [ok, bad], {"source": "world", "seed": 3}, rgb, errors=errors, frame=(rgb, depth, K))
    assert {p.name for p in paths} == {"rgb.png", "depth.png", "K.json", "overlay.png", "poses.json"}

    def no_constants(c):
        raise AssertionError(f"poses.json holds {c}")

    doc = json.loads((tmp_path / "out" / "poses.json").read_text(), parse_constant=no_constants)
    assert doc["profile"] == "quick" and doc["frame"]["seed"] == 3 and doc["frame"]["files"]["depth"] == "depth.png"
    a, b = doc["objects"]
    assert a["name"] == "cracker_box" and a["accepted"] and a["method"] == "detection"
    assert np.allclose(a["T_cam_obj"], ok.T_cam_obj) and a["T_cam_obj"][2][3] == 0.6  # metres
    assert a["depth_error_m"] == 0.004 and a["points"] == 500
    assert a["times_s"]["total"] == pytest.approx(1.8) and a["times_s"]["filter"] == 1.0
    assert a["errors"] == {"add_m": 0.012, "add_s_m": 0.006, "rotation_deg": 3.5, "translation_m": 0.004}
    assert b["T_cam_obj"] is None and not b["accepted"] and b["similarity"] is None and "not segmented" in b["reason"]
    assert b["errors"]["add_s_m"] is None and b["errors"]["rotation_deg"] == 180.0
    # `selfpose estimate --frame OUT` reads what a world run wrote
    rgb2, depth2, K2 = read_frame(tmp_path / "out")
    assert np.array_equal(rgb2, rgb) and np.abs(depth2 - depth).max() < 0.0006 and np.array_equal(K2, K)
    assert not list((tmp_path / "out").glob(".*"))  # no temporary file left behind


def test_results_table_shows_verdict_numbers_and_errors():
    ok, bad = hand_results()
    table = results_table([ok, bad], {"cracker_box": PoseErrors(0.012, 0.006, 3.5, 0.004), "mug": PoseErrors.missing()})
    head, first, second = table.splitlines()
    assert "ADD-S mm" in head
    assert first.split()[:5] == ["cracker_box", "accepted", "0.91", "4.0", "1.8"] and first.split()[5] == "6.0"
    assert second.split()[:2] == ["mug", "failed"] and "not segmented" in second
    assert "ADD-S" not in results_table([ok])


# -- the overlay ---------------------------------------------------------------------------------

@pytest.fixture(scope="module")
def renderer():
    from selfpose.render.renderer import Renderer

    with Renderer() as r:
        yield r


def _band(mask: np.ndarray, px: int = 2) -> np.ndarray:
    kernel = np.ones((2 * px + 1, 2 * px + 1), np.uint8)
    m = mask.astype(np.uint8)
    return (cv2.dilate(m, kernel) > 0) & ~(cv2.erode(m, kernel) > 0)


def _green(img):
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (g > 150) & (r < 120) & (b < 120)


def _red(img):
    r, g, b = (img[..., i].astype(int) for i in range(3))
    return (r > 150) & (g < 120) & (b < 120)


@pytest.mark.parametrize("accepted", [True, False])
def test_overlay_outline_is_green_when_accepted_and_red_when_failed(renderer, accepted):
    from selfpose.estimation.overlay import DIM, pose_overlay
    from selfpose.objects.catalog import Catalog

    model = Catalog().get("cracker_box")
    ok, bad = hand_results()
    pose = ok if accepted else ObjectPose("cracker_box", ok.T_cam_obj, Verdict(False, 0.3, 0.02, 100, "s 0.30 < 0.5"))
    grey = np.full((H, W, 3), 128, np.uint8)
    out = pose_overlay(grey, K, [pose, bad], {"cracker_box": model, "mug": Catalog().get("mug")}, renderer)
    assert out.shape == (H, W, 3) and out.dtype == np.uint8

    mask = renderer.render(K, (W, H), [(model, pose.T_cam_obj)]).mask == 1
    band = _band(mask)
    assert mask.sum() > 500
    green, red = (_green(out) & band).sum(), (_red(out) & band).sum()
    if accepted:
        assert green > 0.3 * band.sum() / 2 and green > 5 * red, (green, red)
    else:
        assert red > 0.3 * band.sum() / 2 and red > 5 * green, (green, red)

    # the x axis (red) runs from the origin to half the diameter along the object's x
    mid = project(K, (pose.T_cam_obj[:3, 3] + [0.25 * model.diameter, 0, 0])[None])[0]
    u, v = int(round(mid[0])), int(round(mid[1]))
    assert _red(out[v - 1:v + 2, u - 1:u + 2]).any()
    # away from the drawing the frame is dimmed, not painted
    assert (out[H - 3, 3] == int(128 * DIM)).all()
    # the object without a pose is listed in the top-left corner, in red
    assert _red(out[:30, :W // 2]).sum() > 20
    assert not np.array_equal(out[:30, :W // 2], np.full((30, W // 2, 3), int(128 * DIM), np.uint8))


def test_default_view_is_the_standard_one():
    from selfpose.collect.waypoints import default_view

    centre = np.array([0.5, 0.1, 0.0])
    view = default_view(centre)
    assert np.allclose(view.target, centre + [0, 0, 0.05])
    d = view.eye - view.target
    assert np.linalg.norm(d) == pytest.approx(0.5)
    assert math.degrees(math.asin(d[2] / 0.5)) == pytest.approx(55.0)
    assert d[0] < 0 and abs(d[1]) < 1e-9  # from the robot's side (azimuth 180°)
