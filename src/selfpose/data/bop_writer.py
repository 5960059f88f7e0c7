"""Writing self-labelled frames as a BOP dataset, atomically and resumably.

The layout is the one :mod:`selfpose.data.bop` reads. A :class:`BopWriter`
opens (or starts) a dataset root: it writes ``models/`` and ``objects.json``
for objects it has not seen before and checks that the ones it has are the
same models (content hash), so obj ids stay stable across runs. A scene is
written into ``<split>/.<id>.partial/`` and renamed to ``<split>/<id>/`` only by
:meth:`SceneWriter.finish`; every file goes through a temporary name and a
rename. A process killed at any moment therefore leaves finished scenes intact
and at most one ``.partial`` folder, which the next :class:`BopWriter` on that
root removes; :meth:`BopWriter.next_scene_id` then continues after the last
finished scene.

One writer per root at a time: two processes writing scenes of one root would
race for scene ids.

Masks and ``scene_gt_info`` are computed from the labels with the system's
renderer as described in :mod:`selfpose.data.bop_gt_info`, against the depth
as stored (quantized to ``depth_scale_mm``), so they are what the BOP
toolkit's ``calc_gt_info`` and ``calc_gt_masks`` compute from the same files.
"""

from __future__ import annotations

import errno
import io
import json
import os
import shutil
from collections.abc import Mapping, Sequence
from pathlib import Path

import numpy as np

from selfpose.cache import atomic_write_bytes
from selfpose.data.bop import (
    CAMERA_FILE,
    DEFAULT_SPLIT,
    DEPTH_DIR,
    FORMAT,
    FORMAT_VERSION,
    MASK_DIR,
    MASK_VISIB_DIR,
    MM_PER_M,
    MODELS_DIR,
    MODELS_INFO,
    OBJECTS_FILE,
    RGB_DIR,
    SCENE_CAMERA,
    SCENE_GT,
    SCENE_GT_INFO,
    DatasetError,
    finished_scene_ids,
    image_stem,
    json_bytes,
    load_json,
    mask_stem,
    model_path,
    pose_to_bop,
    read_objects_file,
    scene_name,
)
from selfpose.data.bop_gt_info import VISIBILITY_DELTA_MM, LabelGtInfo, label_gt_info, render_label_depth
from selfpose.data.bop_models import model_files, models_info_entry
from selfpose.data.frame_files import parse_K
from selfpose.geometry import invert
from selfpose.objects.model import ObjectModel
from selfpose.render.renderer import Renderer

DEFAULT_DEPTH_SCALE_MM = 0.1  # mm per depth unit: uint16 reaches 6.5535 m in steps of 0.1 mm
PARTIAL_SUFFIX = ".partial"
_MAX_DEPTH_UNITS = np.iinfo(np.uint16).max
# what a root may hold before its objects.json exists: what an interrupted first start writes
_FRESH_ROOT_ENTRIES = {MODELS_DIR, CAMERA_FILE}
# zlib level of the written PNGs: a 640 × 480 colour and depth image took 226 ms at PNG's default (6) and 45 ms at 1,
# for files 17 % larger (measured on a collected frame, 2-core AMD EPYC): saving was a quarter of a scene's time
PNG_COMPRESS_LEVEL = 1


def _png(image: np.ndarray) -> bytes:
    from PIL import Image

    buf = io.BytesIO()
    Image.fromarray(image).save(buf, format="PNG", compress_level=PNG_COMPRESS_LEVEL)
    return buf.getvalue()


def _is_disk_full(err: OSError) -> bool:
    return err.errno in (errno.ENOSPC, errno.EDQUOT)


def depth_units(depth_m: np.ndarray, depth_scale_mm: float) -> np.ndarray:
    """Depth (H, W) metres → uint16 units of ``depth_scale_mm`` mm; 0 (no measurement) where invalid or beyond the range.

    Depth past the largest value (65535 units) is written as missing, not
    clipped: a clipped value would be a wrong measurement.
    """
    depth = np.nan_to_num(np.asarray(depth_m, dtype=np.float64), nan=0.0, posinf=0.0, neginf=0.0)
    units = np.round(depth * MM_PER_M / depth_scale_mm)
    units[(units < 0) | (units > _MAX_DEPTH_UNITS)] = 0
    return units.astype(np.uint16)


def json_bytes_plain(doc: Mapping) -> bytes:
    """A small JSON document (not keyed by ids), indented."""
    return (json.dumps(doc, indent=1, sort_keys=False) + "\n").encode()


class BopWriter:
    """A BOP dataset root being written: its object models and ids, its finished scenes, new scenes.

    Args:
        root: dataset folder; created if missing. An existing folder must be a
            selfpose dataset (``objects.json``) or empty.
        models: name → catalog model of every object the labels may name. Objects
            already in the dataset keep their obj id and must be the same model
            (content hash); new ones get the next free ids.
        renderer: the renderer for masks; default: one made on the first image and
            released by :meth:`close`.
        split: the split folder the scenes go to.
        depth_scale_mm: millimetres per unit of the stored depth.
        visibility_delta_mm: the visibility test's tolerance (see :mod:`selfpose.data.bop_gt_info`).

    Raises:
        DatasetError: the root is not a selfpose dataset, a model differs from the one
            its obj id was written for, the dataset's files are inconsistent, or the disk is full.
    """

    def __init__(
        self,
        root: str | os.PathLike,
        models: Mapping[str, ObjectModel],
        renderer: Renderer | None = None,
        split: str = DEFAULT_SPLIT,
        depth_scale_mm: float = DEFAULT_DEPTH_SCALE_MM,
        visibility_delta_mm: float = VISIBILITY_DELTA_MM,
    ) -> None:
        if not (np.isfinite(depth_scale_mm) and depth_scale_mm > 0):
            raise ValueError(f"depth_scale_mm must be positive, got {depth_scale_mm}")
        if not split or split.startswith(".") or "/" in split or split in _FRESH_ROOT_ENTRIES | {OBJECTS_FILE}:
            raise ValueError(f"split must be a plain folder name, got {split!r}")
        for name, model in models.items():
            if name != model.name:
                raise ValueError(f"models[{name!r}] is the model of {model.name!r}")
        self.root = Path(root)
        self.split = split
        self.depth_scale_mm = float(depth_scale_mm)
        self.visibility_delta_mm = float(visibility_delta_mm)
        self.models = dict(models)
        self._renderer = renderer
        self._owns_renderer = False
        self._open_scene: SceneWriter | None = None
        try:
            self.obj_ids = self._open_root()
            self._remove_partial_scenes()
        except OSError as e:
            if _is_disk_full(e):
                raise DatasetError(f"disk full while starting the dataset {self.root}") from e
            raise

    # -- the root ---------------------------------------------------------------------------------

    def _open_root(self) -> dict[str, int]:
        """Check or start ``objects.json`` and ``models/``; write the models not yet in it. Returns name → obj id."""
        objects_path = self.root / OBJECTS_FILE
        if objects_path.is_file():
            known = read_objects_file(self.root)
            info_path = self.root / MODELS_DIR / MODELS_INFO
            info = load_json(info_path, "the models_info.json of a selfpose dataset")
            if not isinstance(info, dict):
                raise DatasetError(f"{info_path} must map object ids to records")
            for name, rec in known.items():
                if str(rec["obj_id"]) not in info or not model_path(self.root, rec["obj_id"]).is_file():
                    raise DatasetError(f"{self.root}: object {name!r} has obj_id {rec['obj_id']} in {OBJECTS_FILE} but no model under {MODELS_DIR}/")
        elif self.root.exists():
            if not self.root.is_dir():
                raise DatasetError(f"{self.root} is a file, not a dataset folder")
            extra = sorted(p.name for p in self.root.iterdir() if not p.name.startswith(".") and p.name not in _FRESH_ROOT_ENTRIES)
            if extra:
                raise DatasetError(f"{self.root} is not a selfpose BOP dataset (no {OBJECTS_FILE}) and not empty ({', '.join(extra[:3])}{', …' if len(extra) > 3 else ''}); refusing to write into it")
            known, info = {}, {}
        else:
            known, info = {}, {}
        for name, model in self.models.items():
            if name in known and known[name]["content_hash"] != model.content_hash:
                raise DatasetError(
                    f"{self.root}: object {name!r} (obj_id {known[name]['obj_id']}) was written from another model "
                    f"(hash {known[name]['content_hash'][:12]}, now {model.short_hash}); start a new dataset root"
                )
        new = [name for name in self.models if name not in known]
        next_id = max((rec["obj_id"] for rec in known.values()), default=0) + 1
        for obj_id, name in enumerate(new, start=next_id):
            model = self.models[name]
            for file_name, data in model_files(model, obj_id).items():
                atomic_write_bytes(self.root / MODELS_DIR / file_name, data)
            info[str(obj_id)] = models_info_entry(model)
            known[name] = {"obj_id": obj_id, "content_hash": model.content_hash}
        if new or not objects_path.is_file():
            # models_info first, objects.json last: a kill in between leaves ids that the next start assigns again
            atomic_write_bytes(self.root / MODELS_DIR / MODELS_INFO, json_bytes({int(k): v for k, v in info.items()}))
            doc = {"format": FORMAT, "version": FORMAT_VERSION, "objects": dict(sorted(known.items(), key=lambda kv: kv[1]["obj_id"]))}
            atomic_write_bytes(objects_path, json_bytes_plain(doc))
        return {name: rec["obj_id"] for name, rec in known.items()}

    @property
    def split_dir(self) -> Path:
        return self.root / self.split

    def _remove_partial_scenes(self) -> None:
        if self.split_dir.is_dir():
            for p in self.split_dir.iterdir():
                if p.is_dir() and p.name.startswith(".") and p.name.endswith(PARTIAL_SUFFIX):
                    shutil.rmtree(p, ignore_errors=True)

    def completed_scenes(self) -> list[int]:
        """Ids of the finished scenes of this writer's split, ascending."""
        return finished_scene_ids(self.split_dir)

    def next_scene_id(self) -> int:
        """The id after the last finished scene (0 for a new dataset)."""
        done = self.completed_scenes()
        return done[-1] + 1 if done else 0

    def begin_scene(self, scene_id: int | None = None) -> SceneWriter:
        """Start scene ``scene_id`` (default :meth:`next_scene_id`) in its ``.partial`` folder.

        One scene at a time: DatasetError while another scene of this writer is
        open (finish or abort it first), or when scene ``scene_id`` is finished already.
        """
        if self._open_scene is not None and self._open_scene.is_open:
            raise DatasetError(f"scene {self._open_scene.scene_id} of {self.split_dir} is still open; finish or abort it before beginning another")
        scene_id = self.next_scene_id() if scene_id is None else int(scene_id)
        if scene_id < 0 or scene_id > 999_999:
            raise ValueError(f"scene ids have 6 digits, got {scene_id}")
        if scene_id in self.completed_scenes():
            raise DatasetError(f"scene {scene_id} of {self.split_dir} is finished already")
        tmp = self.split_dir / f".{scene_name(scene_id)}{PARTIAL_SUFFIX}"
        shutil.rmtree(tmp, ignore_errors=True)
        try:
            tmp.mkdir(parents=True)
        except OSError as e:
            if _is_disk_full(e):
                raise DatasetError(f"disk full while starting scene {scene_id} in {self.split_dir}") from e
            raise
        self._open_scene = SceneWriter(self, scene_id, tmp)
        return self._open_scene

    def adopt_scene(self, source_root: str | os.PathLike, source_id: int, scene_id: int | None = None, extra: Mapping[str, bytes] | None = None) -> Path:
        """Move finished scene ``source_id`` of another dataset root (a parallel worker's) into this one as ``scene_id`` (default: the next id).

        The object ids of ``scene_gt.json`` are mapped by name from the source's
        ``objects.json`` to this root's (DatasetError for an object this root lacks or
        whose model differs), ``extra`` files replace their namesakes in the scene, and
        the folder is renamed in one step: the scene is in this dataset whole or not at
        all. Both roots must lie on one file system. Returns the scene's new folder.
        """
        source_root = Path(source_root)
        src = source_root / self.split / scene_name(source_id)
        if not src.is_dir():
            raise DatasetError(f"{src} is not a finished scene")
        scene_id = self.next_scene_id() if scene_id is None else int(scene_id)
        final = self.split_dir / scene_name(scene_id)
        if final.exists():
            raise DatasetError(f"scene {scene_id} of {self.split_dir} exists already")
        theirs = read_objects_file(source_root)
        mine = read_objects_file(self.root)
        ids = {}
        for name, rec in theirs.items():
            if name in mine:
                if mine[name]["content_hash"] != rec["content_hash"]:
                    raise DatasetError(f"{source_root}: object {name!r} was written from another model than in {self.root}")
                ids[rec["obj_id"]] = mine[name]["obj_id"]
        gt = load_json(src / SCENE_GT, "a BOP scene's labels")
        for labels in gt.values():
            for label in labels:
                if label["obj_id"] not in ids:
                    raise DatasetError(f"{src}: obj_id {label['obj_id']} has no object in {self.root}")
                label["obj_id"] = ids[label["obj_id"]]
        atomic_write_bytes(src / SCENE_GT, json_bytes({int(k): v for k, v in gt.items()}))
        for name, data in (extra or {}).items():
            atomic_write_bytes(src / name, data)
        camera = source_root / CAMERA_FILE
        if camera.is_file():
            cam = load_json(camera, "a BOP camera.json")
            self.check_camera(np.array([[cam["fx"], 0, cam["cx"]], [0, cam["fy"], cam["cy"]], [0, 0, 1]]), (cam["width"], cam["height"]))
        self.split_dir.mkdir(parents=True, exist_ok=True)
        os.replace(src, final)
        return final

    # -- shared by the scenes ---------------------------------------------------------------------

    def renderer(self) -> Renderer:
        if self._renderer is None:
            self._renderer = Renderer()
            self._owns_renderer = True
        return self._renderer

    def check_camera(self, K: np.ndarray, size: tuple[int, int]) -> None:
        """Write ``camera.json`` from the first image; DatasetError when a later image has another size."""
        path = self.root / CAMERA_FILE
        if path.is_file():
            cam = load_json(path, "a BOP camera.json")
            if (cam.get("width"), cam.get("height")) != size:
                raise DatasetError(f"{path} is for {cam.get('width')}×{cam.get('height')} images; this image is {size[0]}×{size[1]}")
            return
        doc = {"cx": float(K[0, 2]), "cy": float(K[1, 2]), "fx": float(K[0, 0]), "fy": float(K[1, 1]),
               "width": int(size[0]), "height": int(size[1]), "depth_scale": self.depth_scale_mm}
        atomic_write_bytes(path, json_bytes_plain(doc))

    def close(self) -> None:
        """Release the renderer if this writer made it."""
        if self._owns_renderer and self._renderer is not None:
            self._renderer.release()
            self._renderer = None
            self._owns_renderer = False

    def __enter__(self) -> BopWriter:
        return self

    def __exit__(self, *exc) -> None:
        self.close()


class SceneWriter:
    """One scene being written into its ``.partial`` folder; :meth:`finish` makes it part of the dataset.

    As a context manager: an exception in the body aborts the scene (the folder
    is removed); a normal exit finishes it, or aborts it when it holds no image.
    """

    def __init__(self, writer: BopWriter, scene_id: int, tmp_dir: Path) -> None:
        self.writer = writer
        self.scene_id = scene_id
        self.tmp_dir = tmp_dir
        self.final_dir = writer.split_dir / scene_name(scene_id)
        self._camera: dict[int, dict] = {}
        self._gt: dict[int, list[dict]] = {}
        self._gt_info: dict[int, list[dict]] = {}
        self._state = "open"

    @property
    def image_count(self) -> int:
        return len(self._camera)

    @property
    def is_open(self) -> bool:
        """True until the scene is finished or aborted."""
        return self._state == "open"

    def _check_open(self) -> None:
        if self._state != "open":
            raise DatasetError(f"scene {self.scene_id} of {self.writer.split_dir} is {self._state}")

    def add_image(self, rgb: np.ndarray, depth_m: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, labels: Sequence[tuple[str, np.ndarray]]) -> int:
        """Write one labelled image; returns its image id (0, 1, … in this scene).

        Args:
            rgb: (H, W, 3) uint8.
            depth_m: (H, W) metres, 0 or non-finite where nothing was measured.
            K: (3, 3) intrinsics, pixels.
            T_base_cam: (4, 4) the camera in the robot base frame (forward kinematics), metres.
            labels: (object name, T_cam_obj (4, 4) metres) per labelled object; their order
                is the instance order of ``scene_gt`` and the masks.

        Raises:
            ValueError: an argument has the wrong shape or names an object without a model
                (nothing is written; the scene stays open).
            DatasetError: the disk is full (the scene is removed) or the image size differs from the dataset's.
        """
        self._check_open()
        rgb = np.asarray(rgb)
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
        h, w = rgb.shape[:2]
        depth_m = np.asarray(depth_m)
        if depth_m.shape != (h, w):
            raise ValueError(f"depth is {depth_m.shape}, rgb {(h, w)}")
        K = parse_K(K, "K")
        T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if T_base_cam.shape != (4, 4) or not np.all(np.isfinite(T_base_cam)):
            raise ValueError(f"T_base_cam must be a finite (4, 4) transform, got shape {T_base_cam.shape}")
        poses = []
        for name, T_cam_obj in labels:
            if name not in self.writer.models:
                raise ValueError(f"label names {name!r}, which has no model in this writer (models: {', '.join(sorted(self.writer.models))})")
            T = np.asarray(T_cam_obj, dtype=np.float64)
            if T.shape != (4, 4) or not np.all(np.isfinite(T)):
                raise ValueError(f"T_cam_obj of {name!r} must be a finite (4, 4) transform, got shape {T.shape}")
            poses.append((name, T))

        writer = self.writer
        units = depth_units(depth_m, writer.depth_scale_mm)
        measured_mm = units.astype(np.float64) * writer.depth_scale_mm
        image_id = self.image_count
        stem = image_stem(image_id)
        try:
            writer.check_camera(K, (w, h))
            infos = self._label_infos(poses, K, (w, h), measured_mm)
            atomic_write_bytes(self.tmp_dir / RGB_DIR / f"{stem}.png", _png(rgb))
            atomic_write_bytes(self.tmp_dir / DEPTH_DIR / f"{stem}.png", _png(units))
            for k, info in enumerate(infos):
                atomic_write_bytes(self.tmp_dir / MASK_DIR / f"{mask_stem(image_id, k)}.png", _png(info.mask.astype(np.uint8) * 255))
                atomic_write_bytes(self.tmp_dir / MASK_VISIB_DIR / f"{mask_stem(image_id, k)}.png", _png(info.mask_visib.astype(np.uint8) * 255))
        except OSError as e:
            self.abort()
            if _is_disk_full(e):
                raise DatasetError(f"disk full while writing image {image_id} of scene {self.scene_id} under {writer.root}; the unfinished scene was removed") from e
            raise
        R_w2c, t_w2c = pose_to_bop(invert(T_base_cam))
        self._camera[image_id] = {"cam_K": K.reshape(9).tolist(), "depth_scale": writer.depth_scale_mm, "cam_R_w2c": R_w2c, "cam_t_w2c": t_w2c}
        gts = []
        for name, T in poses:
            R, t = pose_to_bop(T)
            gts.append({"obj_id": writer.obj_ids[name], "cam_R_m2c": R, "cam_t_m2c": t})
        self._gt[image_id] = gts
        self._gt_info[image_id] = [info.record for info in infos]
        return image_id

    def _label_infos(self, poses: list[tuple[str, np.ndarray]], K: np.ndarray, size: tuple[int, int], measured_mm: np.ndarray) -> list[LabelGtInfo]:
        """Masks and gt_info of each (name, T_cam_obj) label against the stored depth (H, W) mm."""
        writer = self.writer
        out = []
        for name, T in poses:
            canvas, origin = render_label_depth(writer.renderer(), writer.models[name], K, size, T)
            out.append(label_gt_info(canvas, measured_mm, K, origin, writer.visibility_delta_mm))
        return out

    def finish(self, extra: Mapping[str, bytes] | None = None) -> Path:
        """Write the scene's JSON files and rename its folder to ``<split>/<id>``; returns that folder.

        ``extra`` maps file names to bytes written into the scene folder with them, so
        they become final with the scene (the collection loop's record of the scene).
        Raises DatasetError for a scene without images (abort it instead), for a
        finished scene of the same id, and on a full disk (the scene is removed).
        """
        self._check_open()
        if not self._camera:
            raise DatasetError(f"scene {self.scene_id} holds no image; abort it instead of finishing it")
        if self.final_dir.exists():
            self.abort()
            raise DatasetError(f"{self.final_dir} appeared while this scene was written (two writers on one root?); this scene was removed")
        try:
            atomic_write_bytes(self.tmp_dir / SCENE_CAMERA, json_bytes(self._camera))
            atomic_write_bytes(self.tmp_dir / SCENE_GT, json_bytes(self._gt))
            atomic_write_bytes(self.tmp_dir / SCENE_GT_INFO, json_bytes(self._gt_info))
            for name, data in (extra or {}).items():
                atomic_write_bytes(self.tmp_dir / name, data)
            os.replace(self.tmp_dir, self.final_dir)
        except OSError as e:
            self.abort()
            if _is_disk_full(e):
                raise DatasetError(f"disk full while finishing scene {self.scene_id} under {self.writer.root}; the unfinished scene was removed") from e
            raise
        self._state = "finished"
        return self.final_dir

    def abort(self) -> None:
        """Remove the scene's ``.partial`` folder; the dataset is as before :meth:`BopWriter.begin_scene`."""
        if self._state == "open":
            shutil.rmtree(self.tmp_dir, ignore_errors=True)
            self._state = "aborted"

    def __enter__(self) -> SceneWriter:
        return self

    def __exit__(self, exc_type, exc, tb) -> None:
        if exc_type is not None:
            self.abort()
        elif self._state == "open":
            if self._camera:
                self.finish()
            else:
                self.abort()

