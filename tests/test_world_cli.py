"""``selfpose world snapshot`` and ``selfpose world tour``: files written, errors one line."""

from __future__ import annotations

import json
import sys

import numpy as np
import pytest
from PIL import Image

from selfpose.cli.common import run_guarded
from selfpose.cli.world import app

NAMES = ["--name", "cracker_box", "--name", "tomato_soup_can"]


def run(monkeypatch, capsys, *args) -> tuple[int, str, str]:
    monkeypatch.setattr(sys, "argv", ["selfpose-world", *map(str, args)])
    with pytest.raises(SystemExit) as e:
        run_guarded(app)
    out = capsys.readouterr()
    return e.value.code or 0, out.out, out.err


def test_snapshot_writes_rgb_depth_and_true_outlines(tmp_path, cache, monkeypatch, capsys):
    out = tmp_path / "snap"
    code, stdout, err = run(monkeypatch, capsys, "snapshot", "--out", out, "--seed", 1, "--width", 160,
                            *NAMES, "--cache", cache)
    assert code == 0, err
    rgb = np.asarray(Image.open(out / "snapshot_rgb.png"))
    depth_mm = np.asarray(Image.open(out / "snapshot_depth_mm.png"))
    overlay = np.asarray(Image.open(out / "snapshot_overlay.png"))
    colour = np.asarray(Image.open(out / "snapshot_depth.png"))
    assert rgb.shape == overlay.shape == colour.shape == (120, 160, 3)
    assert depth_mm.dtype == np.uint16 and depth_mm.shape == (120, 160)
    valid = depth_mm[depth_mm > 0]
    assert 200 < np.median(valid) < 1000  # millimetres, the table about half a metre away
    assert np.all(colour[depth_mm == 0] == 0)
    assert not np.array_equal(overlay, rgb)
    meta = json.loads((out / "frames.json").read_text())
    assert sorted(meta["names"]) == ["cracker_box", "tomato_soup_can"]
    assert len(meta["frames"][0]["objects"]) == 2
    assert "cracker_box" in stdout
    # K.json beside the images makes the folder a frame folder for `selfpose estimate --frame`
    from selfpose.data.frame_files import read_frame

    rgb2, depth2, K = read_frame(out)
    assert np.array_equal(rgb2, rgb) and np.allclose(depth2, depth_mm / 1000.0)
    assert np.allclose(K, meta["frames"][0]["K"])


def test_tour_saves_every_reached_view(tmp_path, cache, monkeypatch, capsys):
    out = tmp_path / "tour"
    code, stdout, err = run(monkeypatch, capsys, "tour", "--out", out, "--count", 2, "--width", 160, *NAMES,
                            "--cache", cache)
    assert code == 0, err
    assert (out / "tour_00_rgb.png").is_file() and (out / "tour_01_depth_mm.png").is_file()
    assert np.asarray(Image.open(out / "tour.png")).shape == (120, 320, 3)
    frames = json.loads((out / "frames.json").read_text())["frames"]
    eyes = [np.array(f["T_base_cam_true"])[:3, 3] for f in frames]
    assert np.linalg.norm(eyes[0] - eyes[1]) > 0.3  # opposite ends of the half ring


@pytest.mark.parametrize("args, message", [
    (["snapshot", "--name", "teapot"], "unknown object 'teapot'"),
    (["snapshot", "--objects", "0"], "--objects must be at least 1"),
    (["snapshot", "--name", "cracker_box", "--distance", "3.0"], "no joint configuration"),
    (["tour", "--count", "2", "--name", "cracker_box", "--distance", "3.0"], "reached none"),
])
def test_bad_input_is_one_line_on_stderr(tmp_path, cache, monkeypatch, capsys, args, message):
    code, _, err = run(monkeypatch, capsys, *args, "--out", tmp_path / "o", "--width", 160, "--cache", cache)
    assert code == 1
    # progress bars redraw with carriage returns; the error is the one real line
    lines = [line.rsplit("\r", 1)[-1] for line in err.split("\n")]
    lines = [line for line in lines if line.strip() and "%|" not in line and not line.startswith("pybullet build")]
    assert len(lines) == 1 and lines[0].startswith("error: ") and message in lines[0], err
