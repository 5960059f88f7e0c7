"""A picture of pose estimates: every object's outline and axes at its pose, over the dimmed frame.

All posed objects are rendered together with the system's renderer, so each
outline is the contour of what would be visible of the object at that pose
(its neighbours' estimates occlude it as they would in the image). The outline
is green for a pose the gate accepted and red for one it rejected; the
object's axes (x red, y green, z blue, half its diameter long) start at its
origin. Objects without a pose are listed in the top-left corner.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

import cv2
import numpy as np

from selfpose.estimation.initialization import ObjectPose
from selfpose.geometry import transform_points
from selfpose.objects.model import ObjectModel
from selfpose.render.renderer import Renderer

ACCEPTED_COLOUR = (40, 220, 40)
FAILED_COLOUR = (235, 40, 40)
AXIS_COLOURS = ((255, 0, 0), (0, 255, 0), (0, 0, 255))  # x, y, z
DIM = 0.6  # the frame's brightness under the drawing
AXIS_LENGTH = 0.5  # of the object's diameter
_MIN_Z_M = 1e-3  # points closer to the camera plane than this are not projected


def pose_label(result: ObjectPose) -> str:
    """``"mug s 0.82 e 4 mm"``: the name and the gate's numbers (s, e in millimetres)."""
    v = result.verdict
    s = f"{v.similarity:.2f}" if np.isfinite(v.similarity) else "-"
    e = f"{v.depth_error_m * 1000:.0f} mm" if np.isfinite(v.depth_error_m) else "- mm"
    return f"{result.name} s {s} e {e}"


def pose_overlay(rgb: np.ndarray, K: np.ndarray, results: Sequence[ObjectPose], models: Mapping[str, ObjectModel], renderer: Renderer) -> np.ndarray:
    """(H, W, 3) uint8: ``rgb`` (H, W, 3) uint8 dimmed, each estimate's outline, axes and label drawn on it.

    ``K`` (3, 3) pixels is the frame's camera; ``results`` the estimates (``T_cam_obj``
    (4, 4) metres, or None); ``models`` the catalog model of every named object.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    h, w = rgb.shape[:2]
    out = (rgb.astype(np.float32) * DIM).astype(np.uint8)
    scale = max(w / 640.0, 0.5)
    thick = max(1, int(round(2 * scale)))
    placed = [r for r in results if r.T_cam_obj is not None]
    unplaced = [f"{r.name}: failed ({r.verdict.reason or 'no pose'})" for r in results if r.T_cam_obj is None]
    masks = np.zeros((h, w), np.uint8)
    if placed:
        masks = renderer.render(K, (w, h), [(models[r.name], r.T_cam_obj) for r in placed], colour=False).mask
    labels = []
    for i, r in enumerate(placed, start=1):
        visible = masks == i
        colour = ACCEPTED_COLOUR if r.accepted else FAILED_COLOUR
        contours, _ = cv2.findContours(visible.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, colour, thick, lineType=cv2.LINE_AA)
        _draw_axes(out, K, r.T_cam_obj, AXIS_LENGTH * models[r.name].diameter, thick)
        if visible.any():
            vs, us = np.nonzero(visible)
            labels.append((pose_label(r), (int(us.mean()), int(vs.min())), colour))
        else:  # behind others' estimates or out of the picture
            state = "accepted" if r.accepted else "failed"
            unplaced.append(f"{r.name}: {state} ({r.verdict.reason or 'not visible at its pose'})")
    # labels last: no outline or axis of a neighbour crosses them
    taken: list[tuple[int, int, int, int]] = []
    font_h = cv2.getTextSize("Ag", cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, max(1, int(scale)))[0][1]
    for k, text in enumerate(unplaced):
        _put_label(out, text, 4, (font_h + 6) * (k + 1), FAILED_COLOUR, scale, taken=taken)
    for text, (u, v), colour in labels:
        _put_label(out, text, u, v - 4, colour, scale, centred=True, taken=taken)
    return out


def _draw_axes(image: np.ndarray, K: np.ndarray, T_cam_obj: np.ndarray, length_m: float, thickness: int) -> None:
    """Draw the object frame's x, y, z axes (``length_m`` metres) projected with ``K``, in place."""
    pts = transform_points(T_cam_obj, np.vstack([np.zeros(3), length_m * np.eye(3)]))
    if pts[0, 2] <= _MIN_Z_M:
        return
    h, w = image.shape[:2]
    bound = 8 * max(h, w)  # far outside the image is as good as infinity, and fits cv2's int coordinates
    uv = np.full((4, 2), np.nan)
    front = pts[:, 2] > _MIN_Z_M
    uv[front] = np.clip((pts[front] @ np.asarray(K, dtype=np.float64).T)[:, :2] / pts[front, 2:3], -bound, bound)
    origin = tuple(int(round(x)) for x in uv[0])
    for axis in (2, 1, 0):  # x on top: it is the one most often looked for
        if front[axis + 1]:
            cv2.line(image, origin, tuple(int(round(x)) for x in uv[axis + 1]), AXIS_COLOURS[axis], thickness, cv2.LINE_AA)


def _put_label(image: np.ndarray, text: str, u: int, v: int, colour, scale: float, centred: bool = False,
               taken: list[tuple[int, int, int, int]] | None = None) -> None:
    """Write ``text`` with a dark halo at (u, v) (its left end, or centre), kept inside the image, in place.

    ``taken`` holds the boxes (x0, y0, x1, y1) of labels already written; the
    label moves up or down by a line until it overlaps none (as far as the image allows),
    and its own box is appended.
    """
    h, w = image.shape[:2]
    font, size, thick = cv2.FONT_HERSHEY_SIMPLEX, 0.45 * scale, max(1, int(scale))
    (tw, th), base = cv2.getTextSize(text, font, size, thick)
    while tw > w - 4 and len(text) > 4:  # too long for the picture: shorten, visibly
        text = text[:-4] + "..."
        (tw, th), base = cv2.getTextSize(text, font, size, thick)
    x = int(np.clip(u - tw // 2 if centred else u, 2, max(w - tw - 2, 2)))
    line = th + base + 2
    for shift in (0, -1, 1, -2, 2, -3, 3):
        y = int(np.clip(v + shift * line, th + 2, max(h - base - 2, th + 2)))
        box = (x, y - th - 1, x + tw, y + base)
        if not taken or not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in taken):
            break
    else:
        y = int(np.clip(v, th + 2, max(h - base - 2, th + 2)))
        box = (x, y - th - 1, x + tw, y + base)
    if taken is not None:
        taken.append(box)
    # The halo is the glyphs grown by a pixel: a second, thicker putText would advance differently and smear.
    glyphs = np.zeros((h, w), np.uint8)
    cv2.putText(glyphs, text, (x, y), font, size, 255, thick, cv2.LINE_AA)
    halo = cv2.dilate(glyphs, np.ones((3, 3), np.uint8))[..., None] / 255.0
    alpha = glyphs[..., None] / 255.0
    out = image.astype(np.float32) * (1 - halo)
    out = out * (1 - alpha) + np.asarray(colour, np.float32) * alpha
    image[...] = np.clip(np.round(out), 0, 255).astype(np.uint8)
