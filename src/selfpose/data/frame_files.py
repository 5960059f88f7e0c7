"""One RGB-D frame as files in a folder: ``rgb.png``, ``depth.png`` (uint16 millimetres) and ``K.json``.

The folder is what ``selfpose estimate`` reads with ``--frame`` and writes for
a world frame, so that an estimate can be re-run on the same picture. Units:
millimetres in ``depth.png`` (0 = no depth, BOP's ``depth_scale`` 1.0), metres
in every array this module returns or takes.

Reading is lenient about names so that the folders other tools write work too:
a snapshot folder of ``selfpose world snapshot`` (``<stem>_rgb.png``,
``<stem>_depth_mm.png``) is read as long as it holds a ``K.json``. ``K.json``
may hold the 3×3 matrix itself, ``{"K": [[...], ...]}`` or BOP's
``{"cam_K": [9 numbers, row-major]}``.
"""

from __future__ import annotations

import io
import json
from pathlib import Path

import numpy as np

from selfpose.cache import atomic_write_bytes

RGB_FILE = "rgb.png"
DEPTH_FILE = "depth.png"
K_FILE = "K.json"


class FrameFileError(ValueError):
    """A frame's files are missing or malformed; the message names the file."""


def depth_to_mm(depth: np.ndarray) -> np.ndarray:
    """Depth (H, W) metres → uint16 millimetres (0 = invalid), saturating at 65.535 m."""
    depth = np.nan_to_num(np.asarray(depth, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    return np.clip(np.round(depth * 1000.0), 0, 65535).astype(np.uint16)


def parse_K(data, where: str = "K") -> np.ndarray:
    """Intrinsics (3, 3) pixels from a 3×3 nested list, ``{"K": 3×3}`` or ``{"cam_K": 9 numbers}``."""
    if isinstance(data, dict):
        if "K" in data:
            data = data["K"]
        elif "cam_K" in data:
            data = data["cam_K"]
        else:
            raise FrameFileError(f"{where} holds neither a 3×3 list, 'K' nor 'cam_K'")
    try:
        K = np.asarray(data, dtype=np.float64)
    except (TypeError, ValueError) as e:
        raise FrameFileError(f"{where} is not a matrix of numbers ({e})") from e
    if K.size != 9:
        raise FrameFileError(f"{where} must hold 9 numbers (a 3×3 matrix), got shape {K.shape}")
    K = K.reshape(3, 3)
    if not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0 or not np.allclose(K[2], [0.0, 0.0, 1.0]):
        raise FrameFileError(f"{where} is not a pinhole matrix (positive focal lengths, last row 0 0 1)")
    return K


def read_K(path: Path) -> np.ndarray:
    """Intrinsics (3, 3) from a JSON file in any form :func:`parse_K` accepts."""
    try:
        data = json.loads(Path(path).read_text())
    except FileNotFoundError as e:
        raise FrameFileError(f"{path} does not exist") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise FrameFileError(f"{path} is not readable JSON ({e})") from e
    return parse_K(data, str(path))


def read_rgb(path: Path) -> np.ndarray:
    """(H, W, 3) uint8 sRGB from an image file (grey or RGBA images are converted)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("RGB"), dtype=np.uint8).copy()
    except FileNotFoundError as e:
        raise FrameFileError(f"{path} does not exist") from e
    except (OSError, UnidentifiedImageError) as e:
        raise FrameFileError(f"{path} is not a readable image ({e})") from e


def read_depth_raw(path: Path) -> np.ndarray:
    """(H, W) float64 raw values of a single-channel 16-bit PNG depth image (no scaling applied)."""
    from PIL import Image, UnidentifiedImageError

    try:
        with Image.open(path) as im:
            if im.mode not in ("I;16", "I;16B", "I;16L", "I"):
                raise FrameFileError(f"{path} is a {im.mode} image; depth must be a single-channel 16-bit PNG")
            raw = np.asarray(im)
    except FileNotFoundError as e:
        raise FrameFileError(f"{path} does not exist") from e
    except (OSError, UnidentifiedImageError) as e:
        raise FrameFileError(f"{path} is not a readable image ({e})") from e
    raw = raw.astype(np.float64)
    if (raw < 0).any():
        raise FrameFileError(f"{path} holds negative depth values")
    return raw


def _find(folder: Path, exact: str, suffix: str) -> Path:
    """``folder/exact`` if it exists, else the one file ending in ``suffix``."""
    if (folder / exact).is_file():
        return folder / exact
    matches = sorted(p for p in folder.glob(f"*{suffix}") if p.is_file())
    if len(matches) == 1:
        return matches[0]
    if not matches:
        raise FrameFileError(f"{folder} holds no {exact} (nor a file ending in {suffix})")
    raise FrameFileError(f"{folder} holds no {exact} and several files ending in {suffix}: {', '.join(p.name for p in matches)}")


def frame_paths(folder: str | Path) -> dict[str, Path]:
    """The rgb, depth (millimetres) and K files of a frame folder; FrameFileError if one is missing."""
    folder = Path(folder)
    if not folder.is_dir():
        raise FrameFileError(f"{folder} is not a folder")
    paths = {"rgb": _find(folder, RGB_FILE, "_rgb.png"), "depth": _find(folder, DEPTH_FILE, "_depth_mm.png")}
    if not (folder / K_FILE).is_file():
        raise FrameFileError(f"{folder} holds no {K_FILE} (the camera intrinsics)")
    paths["K"] = folder / K_FILE
    return paths


def read_frame(folder: str | Path) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(rgb (H, W, 3) uint8, depth (H, W) float32 metres (0 = none), K (3, 3)) of a frame folder."""
    paths = frame_paths(folder)
    rgb = read_rgb(paths["rgb"])
    depth = (read_depth_raw(paths["depth"]) / 1000.0).astype(np.float32)  # millimetres on disk
    if depth.shape != rgb.shape[:2]:
        raise FrameFileError(f"{paths['depth']} is {depth.shape[1]}×{depth.shape[0]} but {paths['rgb']} is {rgb.shape[1]}×{rgb.shape[0]}")
    return rgb, depth, read_K(paths["K"])


def _png_bytes(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG")
    return buf.getvalue()


def write_K(path: Path, K: np.ndarray) -> None:
    """Write intrinsics (3, 3) as ``{"K": 3×3}`` JSON, atomically."""
    atomic_write_bytes(Path(path), json.dumps({"K": np.asarray(K, dtype=np.float64).tolist()}, indent=1).encode())


def write_frame(folder: str | Path, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray) -> dict[str, Path]:
    """Write rgb (H, W, 3) uint8, depth (H, W) metres and K (3, 3) as a frame folder; each file atomically."""
    folder = Path(folder)
    paths = {"rgb": folder / RGB_FILE, "depth": folder / DEPTH_FILE, "K": folder / K_FILE}
    atomic_write_bytes(paths["rgb"], _png_bytes(np.asarray(rgb, dtype=np.uint8)))
    atomic_write_bytes(paths["depth"], _png_bytes(depth_to_mm(depth)))
    write_K(paths["K"], K)
    return paths
