"""Looking at the simulated world: a snapshot or a camera tour, saved as images with the true outlines.

These are world-side tools (they draw ground truth), for the CLI and ``make demo``:

- :func:`snapshot`: objects put out, one view from the ring's nearest way point.
- :func:`run_tour`: the camera moves through a ring of way points around the
  workspace (elevation 55°, 0.5 m by default, the half ring on the robot's side
  where the Panda can reach) and every frame is saved.

Per frame they write ``<stem>_rgb.png``, ``<stem>_depth.png`` (colour-mapped,
black = no depth), ``<stem>_depth_mm.png`` (uint16, millimetres, 0 = invalid;
BOP's ``depth_scale`` 1.0) and ``<stem>_overlay.png`` (true object outlines and
names over the RGB), plus ``frames.json`` with K, the believed and true camera
poses, joints, timestamps and the true object poses. A snapshot also writes
``K.json``, so that its folder is a frame folder (:mod:`selfpose.data.frame_files`).
"""

from __future__ import annotations

import json
import math
import os
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from selfpose.data.frame_files import depth_to_mm, write_K
from selfpose.interfaces import Frame
from selfpose.viewsphere import ring_waypoints
from selfpose.world.config import WorldConfig
from selfpose.world.errors import UnreachablePose, WorldError
from selfpose.world.oracle import FrameTruth

#: Colours (RGB) for instance outlines, cycled by instance id.
PALETTE = np.array([
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
    (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (220, 190, 255),
], dtype=np.uint8)


# -- images ---------------------------------------------------------------------------------

def depth_colormap(depth: np.ndarray, near: float | None = None, far: float | None = None) -> np.ndarray:
    """(H, W, 3) uint8 turbo colour map of depth (H, W) metres; invalid (0) pixels are black."""
    import cv2

    valid = depth > 0
    if not valid.any():
        return np.zeros(depth.shape + (3,), np.uint8)
    lo = float(np.percentile(depth[valid], 1)) if near is None else near
    hi = float(np.percentile(depth[valid], 99)) if far is None else far
    t = np.clip((depth - lo) / max(hi - lo, 1e-6), 0, 1)
    bgr = cv2.applyColorMap((255 * (1 - t)).astype(np.uint8), cv2.COLORMAP_TURBO)
    rgb = bgr[..., ::-1].copy()
    rgb[~valid] = 0
    return rgb


def outline_overlay(rgb: np.ndarray, truth: FrameTruth, thickness: int = 2) -> np.ndarray:
    """(H, W, 3) uint8: ``rgb`` dimmed, with every visible instance's true outline and name drawn on it."""
    import cv2

    out = (np.asarray(rgb, dtype=np.float64) * 0.75).astype(np.uint8)
    scale = max(0.3, rgb.shape[1] / 1280)
    for i in truth.visible_ids():
        mask = truth.mask(i).astype(np.uint8)
        colour = tuple(int(c) for c in PALETTE[(i - 1) % len(PALETTE)])
        contours, _ = cv2.findContours(mask, cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, colour, thickness, lineType=cv2.LINE_AA)
        vs, us = np.nonzero(mask)
        label = truth.names.get(i, str(i))
        org = (int(us.mean()) - int(len(label) * 9 * scale), int(vs.mean()))
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 2, cv2.LINE_AA)
        cv2.putText(out, label, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)
    return out


def _save_png(path: Path, image: np.ndarray) -> None:
    from PIL import Image

    tmp = path.with_name(f".{path.name}.tmp")
    Image.fromarray(image).save(tmp, format="PNG")
    os.replace(tmp, path)


def save_frame(frame: Frame, truth: FrameTruth, out: Path, stem: str) -> dict[str, Path]:
    """Write one frame's four images under ``out``; returns their paths by kind."""
    out.mkdir(parents=True, exist_ok=True)
    paths = {
        "rgb": out / f"{stem}_rgb.png",
        "depth": out / f"{stem}_depth.png",
        "depth_mm": out / f"{stem}_depth_mm.png",
        "overlay": out / f"{stem}_overlay.png",
    }
    _save_png(paths["rgb"], frame.rgb)
    _save_png(paths["depth"], depth_colormap(frame.depth))
    _save_png(paths["depth_mm"], depth_to_mm(frame.depth))
    _save_png(paths["overlay"], outline_overlay(frame.rgb, truth))
    return paths


def contact_sheet(images: list[np.ndarray], columns: int = 4) -> np.ndarray:
    """Tile equally sized (H, W, 3) images into one grid image."""
    h, w = images[0].shape[:2]
    rows = math.ceil(len(images) / columns)
    cols = min(columns, len(images))
    sheet = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, columns)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = img
    return sheet


def _frame_record(frame: Frame, truth: FrameTruth, stem: str) -> dict:
    return {
        "stem": stem,
        "frame_id": frame.frame_id,
        "timestamp": frame.timestamp,
        "K": frame.K.tolist(),
        "T_base_cam_believed": frame.T_base_cam.tolist(),
        "T_base_cam_true": truth.T_base_cam.tolist(),
        "joint_positions_measured": frame.joint_positions.tolist(),
        "objects": [{"instance_id": i, "name": truth.names[i], "T_base_obj": truth.T_base_obj[i].tolist(),
                     "T_cam_obj": truth.T_cam_obj[i].tolist(), "visible_pixels": int((truth.labels == i).sum())}
                    for i in sorted(truth.T_base_obj)],
    }


# -- snapshot and tour ---------------------------------------------------------------------

@dataclass
class TourResult:
    """What a snapshot or tour wrote.

    Attributes:
        out: the output folder.
        frames: per saved frame, its image paths by kind.
        names: the objects put out.
        skipped: azimuths (degrees) of way points the arm could not reach.
        sheet: the contact sheet of all overlays, if written.
    """

    out: Path
    frames: list[dict[str, Path]] = field(default_factory=list)
    names: list[str] = field(default_factory=list)
    skipped: list[float] = field(default_factory=list)
    sheet: Path | None = None


def _prepare(out: Path, config: WorldConfig | None, catalog, cache_dir, objects: int, names, seed: int):
    from selfpose.world.factory import make_world

    config = config or WorldConfig(seed=seed)
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    world = make_world(config, catalog, cache_dir)
    try:
        presented = world.workspace.present(names=names, seed=seed) if names else \
            world.workspace.present(count=objects, seed=seed)
    except BaseException:
        world.close()
        raise
    return world, presented, out


def _write_json(path: Path, data) -> None:
    tmp = path.with_name(f".{path.name}.tmp")
    tmp.write_text(json.dumps(data, indent=1))
    os.replace(tmp, path)


def snapshot(out: str | os.PathLike, *, elevation_deg: float, azimuth_deg: float, distance: float, target_height_m: float,
             objects: int = 5, seed: int = 0, names: list[str] | None = None,
             config: WorldConfig | None = None, catalog=None, cache_dir=None, progress: bool = True) -> TourResult:
    """Put out ``objects`` random objects (or ``names``) with ``seed``, take one frame, save it under ``out``.

    The camera looks at the point ``target_height_m`` above the workspace centre from
    ``distance`` metres at ``elevation_deg`` and ``azimuth_deg`` (180 = from the robot's side);
    the command line passes the collection's standard view.
    """
    from tqdm import tqdm

    with tqdm(total=3, desc="snapshot", unit="step", disable=not progress) as bar:
        bar.set_postfix_str("putting objects out")
        world, presented, out = _prepare(out, config, catalog, cache_dir, objects, names, seed)
        with world:
            bar.update()
            bar.set_postfix_str("moving the camera")
            target = np.asarray(world.workspace.centre, dtype=np.float64) + [0.0, 0.0, target_height_m]
            wp = ring_waypoints(target, math.radians(elevation_deg), distance, 1,
                                azimuth_range=(math.radians(azimuth_deg), math.radians(azimuth_deg)))[0]
            world.robot.move_camera_look_at(wp.eye, wp.target, wp.up)
            bar.update()
            bar.set_postfix_str("capturing")
            frame = world.camera.capture()
            truth = world.oracle.truth(frame)
            paths = save_frame(frame, truth, out, "snapshot")
            _write_json(out / "frames.json", {"names": presented, "seed": seed, "frames": [_frame_record(frame, truth, "snapshot")]})
            paths["K"] = out / "K.json"  # with the rgb and depth_mm files: a frame folder `selfpose estimate --frame` reads
            write_K(paths["K"], frame.K)
            bar.update()
    return TourResult(out=out, frames=[paths], names=presented)


def run_tour(out: str | os.PathLike, *, elevation_deg: float, distance: float, target_height_m: float,
             objects: int = 5, seed: int = 0, names: list[str] | None = None,
             count: int = 8, azimuth_range_deg: tuple[float, float] = (90.0, 270.0), config: WorldConfig | None = None,
             catalog=None, cache_dir=None, progress: bool = True) -> TourResult:
    """Put objects out, move the camera through a ring of ``count`` way points and save every frame.

    The ring looks at the point ``target_height_m`` above the workspace centre from
    ``distance`` metres at ``elevation_deg``; ``azimuth_range_deg`` is the arc
    (180 = on the robot's side; the Panda cannot reach the far side at 55° and 0.5 m).
    Unreachable way points are skipped and listed in the result. Writes
    ``tour_XX_*.png`` per frame, ``tour.png`` (all overlays) and ``frames.json``.
    """
    from tqdm import tqdm

    bar = tqdm(total=count + 1, desc="world tour", unit="step", disable=not progress)
    bar.set_postfix_str("putting objects out")
    try:
        world, presented, out = _prepare(out, config, catalog, cache_dir, objects, names, seed)
    except BaseException:
        bar.close()
        raise
    bar.update()
    result = TourResult(out=out, names=presented)
    records, overlays = [], []
    with world, bar:
        target = np.asarray(world.workspace.centre, dtype=np.float64) + [0.0, 0.0, target_height_m]
        wps = ring_waypoints(target, math.radians(elevation_deg), distance, count,
                             azimuth_range=(math.radians(azimuth_range_deg[0]), math.radians(azimuth_range_deg[1])))
        for k, wp in enumerate(wps):
            bar.set_postfix_str(f"view {k + 1}/{count} at {math.degrees(wp.azimuth):.0f} deg")
            try:
                world.robot.move_camera_look_at(wp.eye, wp.target, wp.up)
            except UnreachablePose:
                result.skipped.append(round(math.degrees(wp.azimuth), 1))
                bar.update()
                continue
            frame = world.camera.capture()
            truth = world.oracle.truth(frame)
            stem = f"tour_{k:02d}"
            result.frames.append(save_frame(frame, truth, out, stem))
            records.append(_frame_record(frame, truth, stem))
            overlays.append(outline_overlay(frame.rgb, truth))
            bar.update()
        bar.set_postfix_str("done")
        if not overlays:
            raise WorldError("the arm reached none of the tour's way points; try a higher --elevation or a "
                             "shorter --distance")
        result.sheet = out / "tour.png"
        _save_png(result.sheet, contact_sheet(overlays))
        _write_json(out / "frames.json", {"names": presented, "seed": seed, "skipped_azimuths_deg": result.skipped,
                                          "frames": records})
    return result
