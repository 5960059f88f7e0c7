"""Reading BOP datasets (https://bop.felk.cvut.cz/datasets/): layout, scenes, labels, models and counts.

A dataset root holds ``camera.json`` (``cx, cy, fx, fy, width, height`` pixels,
``depth_scale`` mm per depth unit), ``models/`` (``obj_XXXXXX.ply`` in
millimetres and ``models_info.json``) and one folder per split (``train/``)
with one folder per scene (``000000/``). A scene folder holds

- ``scene_camera.json``: per image id ``cam_K`` (9 numbers, row-major, pixels),
  ``depth_scale`` (mm per depth unit), ``cam_R_w2c`` (9, row-major) and
  ``cam_t_w2c`` (3, mm): the world (for selfpose: the robot base) in the camera;
- ``scene_gt.json``: per image id a list of ``{obj_id, cam_R_m2c (9), cam_t_m2c (3, mm)}``;
- ``scene_gt_info.json``: per image id, per instance ``bbox_obj``, ``bbox_visib``
  (``[x, y, w, h]`` pixels, ``[-1, -1, -1, -1]`` when nothing is visible),
  ``px_count_all``, ``px_count_valid``, ``px_count_visib``, ``visib_fract``;
- ``rgb/<im>.png``, ``depth/<im>.png`` (uint16, times ``depth_scale`` = mm),
  ``mask/<im>_<k>.png`` and ``mask_visib/<im>_<k>.png`` (0/255, instance k of image im).

JSON keys are decimal image ids as strings; ids in file names have 6 digits.
selfpose adds ``objects.json`` at the root (object name → ``obj_id`` and the
model's content hash), which keeps ids stable across resumed runs. Folders
whose name starts with a dot are unfinished scenes and are not part of the
dataset. Millimetres stay at this file boundary: every array this module
returns is in metres (poses ``T_a_b`` 4×4), pixels or plain counts.
"""

from __future__ import annotations

import json
from collections import Counter, defaultdict
from collections.abc import Mapping
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from selfpose.data.frame_files import FrameFileError, parse_K, read_depth_raw, read_rgb
from selfpose.geometry import invert

CAMERA_FILE = "camera.json"
MODELS_DIR = "models"
MODELS_INFO = "models_info.json"
OBJECTS_FILE = "objects.json"
SCENE_CAMERA = "scene_camera.json"
SCENE_GT = "scene_gt.json"
SCENE_GT_INFO = "scene_gt_info.json"
RGB_DIR, DEPTH_DIR, MASK_DIR, MASK_VISIB_DIR = "rgb", "depth", "mask", "mask_visib"
DEFAULT_SPLIT = "train"
FORMAT = "selfpose-bop"  # the "format" entry of objects.json
FORMAT_VERSION = 1
NO_BBOX = (-1, -1, -1, -1)
MM_PER_M = 1000.0


class DatasetError(FrameFileError):
    """A dataset root or one of its files is missing, malformed or inconsistent; the message names it."""


# -- layout --------------------------------------------------------------------------------------

def image_stem(image_id: int) -> str:
    """BOP's file stem of an image id: 6 digits."""
    return f"{int(image_id):06d}"


def mask_stem(image_id: int, instance: int) -> str:
    """BOP's file stem of instance ``instance`` (its index in the image's ``scene_gt`` list) of an image."""
    return f"{int(image_id):06d}_{int(instance):06d}"


def scene_name(scene_id: int) -> str:
    return f"{int(scene_id):06d}"


def model_path(root: str | Path, obj_id: int) -> Path:
    """``root/models/obj_XXXXXX.ply``."""
    return Path(root) / MODELS_DIR / f"obj_{int(obj_id):06d}.ply"


def json_bytes(content: Mapping) -> bytes:
    """A BOP JSON file's bytes: one top-level key per line, in numeric order when the keys are ints.

    The same layout as the BOP toolkit's ``inout.save_json``; int keys become
    decimal strings, which its ``load_json(keys_to_int=True)`` turns back into ints.
    """
    items = sorted(content.items(), key=lambda kv: (isinstance(kv[0], str), kv[0]))
    lines = [f"  {json.dumps(str(k))}: {json.dumps(v, sort_keys=True)}" for k, v in items]
    return ("{\n" + ",\n".join(lines) + "\n}\n").encode()


def load_json(path: Path, what: str = "a BOP JSON file"):
    """Parsed JSON of ``path``; DatasetError naming the file when it is missing or unreadable."""
    try:
        return json.loads(Path(path).read_text())
    except FileNotFoundError as e:
        raise DatasetError(f"{path} does not exist (is it {what}?)") from e
    except (OSError, UnicodeDecodeError, json.JSONDecodeError) as e:
        raise DatasetError(f"{path} is not readable JSON ({e})") from e


def _per_image(path: Path, what: str) -> dict[int, object]:
    raw = load_json(path, what)
    if not isinstance(raw, dict):
        raise DatasetError(f"{path} must map image ids to records")
    out = {}
    for key, value in raw.items():
        try:
            out[int(key)] = value
        except ValueError as e:
            raise DatasetError(f"{path}: {key!r} is not an image id") from e
    return dict(sorted(out.items()))


def pose_from_bop(R9, t3_mm, where: str) -> np.ndarray:
    """T (4, 4) metres from BOP's row-major rotation (9 numbers) and translation (3 numbers, mm)."""
    try:
        R = np.asarray(R9, dtype=np.float64).reshape(3, 3)
        t = np.asarray(t3_mm, dtype=np.float64).reshape(3) / MM_PER_M
    except (TypeError, ValueError) as e:
        raise DatasetError(f"{where}: a rotation needs 9 numbers and a translation 3 ({e})") from e
    if not (np.all(np.isfinite(R)) and np.all(np.isfinite(t))):
        raise DatasetError(f"{where}: the pose is not finite")
    T = np.eye(4)
    T[:3, :3], T[:3, 3] = R, t
    return T


def pose_to_bop(T: np.ndarray) -> tuple[list[float], list[float]]:
    """(rotation as 9 numbers row-major, translation as 3 numbers in mm) of T (4, 4) metres."""
    T = np.asarray(T, dtype=np.float64)
    return T[:3, :3].reshape(9).tolist(), (T[:3, 3] * MM_PER_M).tolist()


# -- one scene -----------------------------------------------------------------------------------

def read_scene_camera(scene_dir: str | Path) -> dict[int, dict]:
    """Per image id: ``{"K": (3, 3) pixels, "depth_scale": mm per depth unit}`` from ``scene_camera.json``.

    A missing ``depth_scale`` is 1.0 (depth in millimetres), as in the BOP toolkit.
    Where the file records the world in the camera (``cam_R_w2c``, ``cam_t_w2c``)
    the record also holds ``"T_world_cam"`` (4, 4) metres, the camera in the world
    (in selfpose datasets, the robot base frame).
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
        if "cam_R_w2c" in rec and "cam_t_w2c" in rec:
            cameras[image_id]["T_world_cam"] = invert(pose_from_bop(rec["cam_R_w2c"], rec["cam_t_w2c"], f"{path}: image {key}"))
    return dict(sorted(cameras.items()))


def image_paths(scene_dir: str | Path, image_id: int) -> dict[str, Path]:
    """The rgb and depth files of one image; FrameFileError if one is missing."""
    scene_dir, stem = Path(scene_dir), image_stem(image_id)
    rgb = next((p for p in (scene_dir / RGB_DIR / f"{stem}{ext}" for ext in (".png", ".jpg")) if p.is_file()), None)
    if rgb is None:
        raise FrameFileError(f"{scene_dir / RGB_DIR / stem}.png (or .jpg) does not exist")
    depth = scene_dir / DEPTH_DIR / f"{stem}.png"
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
    return rgb, (depth_mm / MM_PER_M).astype(np.float32), cam["K"]


def read_scene_gt(scene_dir: str | Path) -> dict[int, list[dict]]:
    """Per image id, its labels in ``scene_gt.json`` order: ``{"obj_id": int, "T_cam_obj": (4, 4) metres}``."""
    path = Path(scene_dir) / SCENE_GT
    out = {}
    for image_id, gts in _per_image(path, "a BOP scene's labels").items():
        if not isinstance(gts, list):
            raise DatasetError(f"{path}: image {image_id} must hold a list of labels")
        labels = []
        for k, gt in enumerate(gts):
            if not isinstance(gt, dict) or not {"obj_id", "cam_R_m2c", "cam_t_m2c"} <= gt.keys():
                raise DatasetError(f"{path}: label {k} of image {image_id} needs obj_id, cam_R_m2c and cam_t_m2c")
            labels.append({"obj_id": int(gt["obj_id"]), "T_cam_obj": pose_from_bop(gt["cam_R_m2c"], gt["cam_t_m2c"], f"{path}: label {k} of image {image_id}")})
        out[image_id] = labels
    return out


def read_scene_gt_info(scene_dir: str | Path) -> dict[int, list[dict]]:
    """Per image id, per label: the ``scene_gt_info.json`` record (bboxes in pixels, counts in pixels, ``visib_fract``)."""
    path = Path(scene_dir) / SCENE_GT_INFO
    out = {}
    for image_id, infos in _per_image(path, "a BOP scene's label statistics").items():
        if not isinstance(infos, list) or not all(isinstance(i, dict) for i in infos):
            raise DatasetError(f"{path}: image {image_id} must hold a list of records")
        out[image_id] = infos
    return out


def read_mask(scene_dir: str | Path, image_id: int, instance: int, visible: bool = False) -> np.ndarray:
    """(H, W) bool mask of label ``instance`` of an image: its full silhouette, or with ``visible`` its visible part."""
    from PIL import Image, UnidentifiedImageError

    path = Path(scene_dir) / (MASK_VISIB_DIR if visible else MASK_DIR) / f"{mask_stem(image_id, instance)}.png"
    try:
        with Image.open(path) as im:
            return np.asarray(im.convert("L")) > 127
    except FileNotFoundError as e:
        raise DatasetError(f"{path} does not exist") from e
    except (OSError, UnidentifiedImageError) as e:
        raise DatasetError(f"{path} is not a readable image ({e})") from e


# -- the dataset root ----------------------------------------------------------------------------

@dataclass(frozen=True)
class ModelInfo:
    """One ``models_info.json`` entry, in metres.

    Attributes:
        diameter: largest distance between two model points, metres.
        min: (3,) smallest x, y, z of the model, metres (the corner of its bounding box).
        size: (3,) extents along x, y, z, metres.
        symmetries_discrete: (G, 4, 4) rigid transforms T (metres) in the model frame
            that leave the model unchanged, identity not listed; (0, 4, 4) when none.
        symmetries_continuous: (axis (3,) unit, offset (3,) metres: a point on the axis) pairs.
    """

    diameter: float
    min: np.ndarray
    size: np.ndarray
    symmetries_discrete: np.ndarray
    symmetries_continuous: tuple[tuple[np.ndarray, np.ndarray], ...] = ()


def read_models_info(root: str | Path) -> dict[int, ModelInfo]:
    """Per obj id, its ``models/models_info.json`` entry converted to metres."""
    path = Path(root) / MODELS_DIR / MODELS_INFO
    raw = load_json(path, "a BOP models_info.json")
    if not isinstance(raw, dict):
        raise DatasetError(f"{path} must map object ids to records")
    out = {}
    for key, rec in raw.items():
        try:
            obj_id = int(key)
            discrete = np.asarray(rec.get("symmetries_discrete", []), dtype=np.float64).reshape(-1, 4, 4)
            discrete[:, :3, 3] /= MM_PER_M
            continuous = tuple(
                (np.asarray(s["axis"], dtype=np.float64).reshape(3), np.asarray(s["offset"], dtype=np.float64).reshape(3) / MM_PER_M)
                for s in rec.get("symmetries_continuous", [])
            )
            out[obj_id] = ModelInfo(
                diameter=float(rec["diameter"]) / MM_PER_M,
                min=np.array([rec["min_x"], rec["min_y"], rec["min_z"]], dtype=np.float64) / MM_PER_M,
                size=np.array([rec["size_x"], rec["size_y"], rec["size_z"]], dtype=np.float64) / MM_PER_M,
                symmetries_discrete=discrete,
                symmetries_continuous=continuous,
            )
        except (KeyError, TypeError, ValueError, AttributeError) as e:
            raise DatasetError(f"{path}: entry {key!r} is malformed ({type(e).__name__}: {e})") from e
    return dict(sorted(out.items()))


def read_objects_file(root: str | Path) -> dict[str, dict]:
    """Name → ``{"obj_id": int, "content_hash": str}`` from selfpose's ``objects.json``."""
    path = Path(root) / OBJECTS_FILE
    raw = load_json(path, "a selfpose dataset's object list")
    if not isinstance(raw, dict) or raw.get("format") != FORMAT or not isinstance(raw.get("objects"), dict):
        raise DatasetError(f"{path} is not a selfpose object list (format {FORMAT!r} with 'objects')")
    if raw.get("version") != FORMAT_VERSION:
        raise DatasetError(f"{path} has version {raw.get('version')!r}; this selfpose reads version {FORMAT_VERSION}")
    out = {}
    for name, rec in raw["objects"].items():
        if not isinstance(rec, dict) or not isinstance(rec.get("obj_id"), int) or rec["obj_id"] < 1:
            raise DatasetError(f"{path}: object {name!r} needs a positive integer obj_id")
        out[name] = {"obj_id": rec["obj_id"], "content_hash": str(rec.get("content_hash", ""))}
    ids = [r["obj_id"] for r in out.values()]
    if len(set(ids)) != len(ids):
        dup = sorted(i for i, n in Counter(ids).items() if n > 1)
        raise DatasetError(f"{path}: obj_id {dup[0]} is given to several objects")
    return out


def read_object_ids(root: str | Path) -> dict[str, int]:
    """Object name → BOP obj_id of a selfpose dataset (``objects.json``)."""
    return {name: rec["obj_id"] for name, rec in read_objects_file(root).items()}


def object_names(root: str | Path) -> dict[int, str]:
    """obj_id → name: from ``objects.json`` in a selfpose dataset, ``obj_XXXXXX`` for other BOP datasets."""
    check_dataset(root)
    if (Path(root) / OBJECTS_FILE).is_file():
        return {obj_id: name for name, obj_id in read_object_ids(root).items()}
    return {obj_id: f"obj_{obj_id:06d}" for obj_id in read_models_info(root)}


def check_dataset(root: str | Path) -> Path:
    """``root`` as a Path if it is a BOP dataset root (``objects.json`` or ``models/models_info.json``); else DatasetError."""
    root = Path(root)
    if not root.is_dir():
        raise DatasetError(f"{root} is not a folder (a BOP dataset root)")
    if not ((root / OBJECTS_FILE).is_file() or (root / MODELS_DIR / MODELS_INFO).is_file()):
        raise DatasetError(f"{root} is not a BOP dataset: it holds neither {OBJECTS_FILE} nor {MODELS_DIR}/{MODELS_INFO}")
    return root


def finished_scene_ids(split_dir: Path) -> list[int]:
    """Ids of the finished scenes in a split folder: sub-folders named by 6 digits (dot-folders are unfinished)."""
    if not split_dir.is_dir():
        return []
    return sorted(int(p.name) for p in split_dir.iterdir() if p.is_dir() and len(p.name) == 6 and p.name.isdigit())


def dataset_scenes(root: str | Path, split: str = DEFAULT_SPLIT) -> list[Path]:
    """The finished scene folders of ``split``, by scene id."""
    split_dir = check_dataset(root) / split
    return [split_dir / scene_name(i) for i in finished_scene_ids(split_dir)]


@dataclass(frozen=True)
class DatasetStats:
    """What a dataset holds, as the paper's IV-A counts it ("6,541 images, 22,851 instances").

    Attributes:
        scenes: finished scenes of the split.
        images: images over all of them.
        instances: labels (object instances) over all images.
        instances_per_object: name → labels of that object (0 for a model no label names).
        mean_visib_fract: name → mean visible fraction of its labels (``scene_gt_info``), 0–1.
    """

    scenes: int
    images: int
    instances: int
    instances_per_object: dict[str, int]
    mean_visib_fract: dict[str, float]


def dataset_stats(root: str | Path, split: str = DEFAULT_SPLIT) -> DatasetStats:
    """Count the scenes, images and labels of a dataset's ``split``; DatasetError if it is not a BOP dataset."""
    names = object_names(root)
    scenes = dataset_scenes(root, split)
    images = 0
    per_object: Counter[str] = Counter({name: 0 for name in names.values()})
    visib: defaultdict[str, list[float]] = defaultdict(list)
    for scene in scenes:
        gt = read_scene_gt(scene)
        info = read_scene_gt_info(scene) if (scene / SCENE_GT_INFO).is_file() else {}
        images += len(read_scene_camera(scene))
        for image_id, labels in gt.items():
            for k, label in enumerate(labels):
                name = names.get(label["obj_id"], f"obj_{label['obj_id']:06d}")
                per_object[name] += 1
                records = info.get(image_id, [])
                if k < len(records) and "visib_fract" in records[k]:
                    visib[name].append(float(records[k]["visib_fract"]))
    return DatasetStats(
        scenes=len(scenes),
        images=images,
        instances=sum(per_object.values()),
        instances_per_object=dict(sorted(per_object.items())),
        mean_visib_fract={name: float(np.mean(v)) for name, v in sorted(visib.items())},
    )
