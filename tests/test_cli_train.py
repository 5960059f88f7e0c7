"""The training commands end to end with a handful of steps: checkpoints, loss curves, codebooks land in the cache."""

from __future__ import annotations

import subprocess
import sys

import numpy as np

from selfpose.perception.rotation_grid import RotationGrid


def run(*args, cache):
    proc = subprocess.run([sys.executable, "-m", "selfpose", *args, "--cache", str(cache)], capture_output=True, text=True, timeout=300)
    return proc


def test_train_and_build_codebook_from_the_command_line(tmp_path):
    cache = tmp_path / "cache"
    seg = run("train", "segmentation", "--object", "mug", "--object", "bowl", "--steps", "2", cache=cache)
    assert seg.returncode == 0, seg.stderr
    ckpt = next((cache / "networks").glob("segmentation-*/segmentation.pt"))
    assert (ckpt.parent / "segmentation_loss.png").is_file()

    # The codebook needs a trained auto-encoder first, and says so.
    early = run("codebook", "build", "mug", cache=cache)
    assert early.returncode == 1 and "train autoencoder mug" in early.stderr

    ae = run("train", "autoencoder", "mug", "--steps", "2", cache=cache)
    assert ae.returncode == 0, ae.stderr
    book = run("codebook", "build", "mug", cache=cache)
    assert book.returncode == 0, book.stderr
    (path,) = (cache / "codebooks").glob("mug-*.npz")
    with np.load(path) as z:
        assert z["codes"].shape == (RotationGrid(float(z["step_deg"])).size, 128)
    assert str(RotationGrid(10.0).size) in book.stdout

    bad = run("train", "segmentation", "--profile", "huge", cache=cache)
    assert bad.returncode == 1 and "unknown profile" in bad.stderr
    bad = run("train", "autoencoder", "mug", "--precision", "fp8", cache=cache)
    assert bad.returncode == 1 and "precision must be" in bad.stderr
    # float32 is another setting, so another network in the cache
    fp32 = run("train", "autoencoder", "mug", "--steps", "2", "--precision", "fp32", cache=cache)
    assert fp32.returncode == 0, fp32.stderr
    assert len(list((cache / "networks").glob("autoencoder-mug-*/autoencoder.pt"))) == 2


def test_objects_add_without_training_lists_the_new_object(tmp_path):
    import trimesh

    path = tmp_path / "ball.ply"
    trimesh.creation.icosphere(subdivisions=2, radius=0.04).export(path)
    cache = tmp_path / "cache"
    add = run("objects", "add", str(path), "--no-train", cache=cache)
    assert add.returncode == 0, add.stderr
    assert "added ball" in add.stdout and "warning" in add.stderr  # no colours: renders grey
    listing = run("objects", "list", cache=cache)
    assert listing.returncode == 0 and "ball" in listing.stdout and "imported" in listing.stdout
