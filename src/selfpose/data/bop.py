"""Reading BOP scenes (https://bop.felk.cvut.cz/datasets/): one image's RGB, depth and intrinsics.

A BOP scene folder holds ``scene_camera.json`` (per image id: ``cam_K``, 9
numbers row-major, pixels; ``depth_scale``, millimetres per depth unit),
``rgb/<id>.png`` (or ``.jpg``) and ``depth/<id>.png`` (uint16), ids written
with 6 digits. Millimetres stay at this file boundary: a stored depth value d
is ``d · depth_scale`` mm, and :func:`read_image` returns metres.
"""

from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from selfpose.data.frame_files import FrameFileError, parse_K, read_depth_raw, read_rgb

SCENE_CAMERA = "scene_camera.json"


def image_stem(image_id: int) -> str:
    """BOP's file stem of an image id: 6 digits."""
    return f"{int(image_id):06d}"


def read_scene_camera(scene_dir: str | Path) -> dict[int, dict]:
    """Per image id: ``{"K": (3, 3) pixels, "depth_scale": mm per depth unit}`` from ``scene_camera.json``.

    A missing ``depth_scale`` is 1.0 (depth in millimetres), as in the BOP toolkit.
    """
    path = Path(scene_dir) / SCENE_CAMERA
    try:
        raw = json.loads(path.read_text())
    except FileNotFoundError as e:
        raise FrameFileError(f"{path} does not exist (is {scene_dir} a BOP scene folder?)") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FrameFileError(f"{path} is not readable JSON ({e})") from e
    if not isinstance(raw, dict):
        raise FrameFileError(f"{path} must map image ids to camera records")
    cameras = {}
    for key, rec in raw.items():
        try:
            image_id = int(key)
        except ValueError as e:
            raise FrameFileError(f"{path}: {key!r} is not an image id") from e
        if not isinstance(rec, dict) or "cam_K" not in rec:
            raise FrameFileError(f"{path}: image {key} has no cam_K")
        scale = float(rec.get("depth_scale", 1.0))
        if not np.isfinite(scale) or scale <= 0:
            raise FrameFileError(f"{path}: image {key} has depth_scale {scale}; it must be positive")
        cameras[image_id] = {"K": parse_K(rec["cam_K"], f"{path}: cam_K of image {key}"), "depth_scale": scale}
    return cameras


def image_paths(scene_dir: str | Path, image_id: int) -> dict[str, Path]:
    """The rgb and depth files of one image; FrameFileError if one is missing."""
    scene_dir, stem = Path(scene_dir), image_stem(image_id)
    rgb = next((p for p in (scene_dir / "rgb" / f"{stem}{ext}" for ext in (".png", ".jpg")) if p.is_file()), None)
    if rgb is None:
        raise FrameFileError(f"{scene_dir / 'rgb' / stem}.png (or .jpg) does not exist")
    depth = scene_dir / "depth" / f"{stem}.png"
    if not depth.is_file():
        raise FrameFileError(f"{depth} does not exist")
    return {"rgb": rgb, "depth": depth}


def read_image(scene_dir: str | Path, image_id: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth (H, W) float32 metres (0 = none), K (3, 3) pixels) of one BOP image."""
    cameras = read_scene_camera(scene_dir)
    if int(image_id) not in cameras:
        raise FrameFileError(f"{Path(scene_dir) / SCENE_CAMERA} has no image {image_id}")
    cam = cameras[int(image_id)]
    paths = image_paths(scene_dir, image_id)
    rgb = read_rgb(paths["rgb"])
    depth_mm = read_depth_raw(paths["depth"]) * cam["depth_scale"]
    if depth_mm.shape != rgb.shape[:2]:
        raise FrameFileError(f"{paths['depth']} and {paths['rgb']} differ in size")
    return rgb, (depth_mm / 1000.0).astype(np.float32), cam["K"]
