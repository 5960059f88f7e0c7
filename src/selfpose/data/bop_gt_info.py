"""Masks and ``scene_gt_info`` of a label, the way the BOP toolkit's ``calc_gt_info`` and ``calc_gt_masks`` compute them.

For one label (an object at its label pose) the model's depth is rendered
alone. Both that depth and the measured depth are turned into distance images
(distance from the camera centre, ``|K⁻¹ (u, v, 1)ᵀ| · z``), and a pixel of the
model is visible when

    d_model − d_measured ≤ δ   or   d_measured = 0 (no measurement)

(BOP's ``bop19`` visibility, δ = 15 mm). Then:

- ``px_count_all``: pixels of the model's whole silhouette, including the part
  that falls outside the image (the toolkit renders on a canvas three times the
  image in each direction; here the canvas grows only as far as the model's
  projection reaches, up to the same bound);
- ``px_count_valid``: silhouette pixels inside the image with a measured depth;
- ``px_count_visib``: visible pixels; ``visib_fract`` = visib / all (0 when all is 0);
- ``bbox_obj``: ``[x, y, w, h]`` of the whole silhouette (not clipped to the image, so
  x or y may be negative), ``bbox_visib`` of the visible pixels; both
  ``[-1, -1, -1, -1]`` when no pixel is visible. As in the toolkit's
  ``calc_2d_bbox``, w = x_max − x_min and h = y_max − y_min (a one-pixel box has w = 0).

``mask/`` holds the silhouette inside the image, ``mask_visib/`` the visible pixels.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from selfpose.data.bop import MM_PER_M, NO_BBOX
from selfpose.geometry import backproject, transform_points
from selfpose.objects.model import ObjectModel
from selfpose.render.renderer import Renderer

VISIBILITY_DELTA_MM = 15.0  # the toolkit's tolerance for every dataset but ITODD (5 mm)
_MIN_Z_M = 1e-6  # a model point this close to the camera plane does not project: the canvas takes its largest size


@dataclass(frozen=True)
class LabelGtInfo:
    """The masks and the ``scene_gt_info`` record of one label.

    Attributes:
        mask: (H, W) bool, the model's silhouette inside the image.
        mask_visib: (H, W) bool, its visible pixels.
        record: the ``scene_gt_info.json`` entry (ints, and ``visib_fract`` a float in [0, 1]).
    """

    mask: np.ndarray
    mask_visib: np.ndarray
    record: dict


def distance_image(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """(H, W) float64 distance of each pixel's point from the camera centre, in the units of ``depth`` (H, W); 0 where depth is 0."""
    return np.linalg.norm(backproject(depth, K), axis=-1)


def bbox_xywh(mask: np.ndarray, offset: tuple[int, int] = (0, 0)) -> list[int]:
    """``[x, y, w, h]`` pixels of a (H, W) bool mask, shifted by ``offset`` (x, y); w = x_max − x_min; ``[-1] * 4`` when empty."""
    vs, us = np.nonzero(mask)
    if len(us) == 0:
        return list(NO_BBOX)
    x, y = int(us.min()) + offset[0], int(vs.min()) + offset[1]
    return [x, y, int(us.max() - us.min()), int(vs.max() - vs.min())]


def label_gt_info(model_depth_mm: np.ndarray, measured_depth_mm: np.ndarray, K: np.ndarray, origin: tuple[int, int] = (0, 0), delta_mm: float = VISIBILITY_DELTA_MM) -> LabelGtInfo:
    """Masks and ``scene_gt_info`` record of one label from depth images in millimetres.

    Args:
        model_depth_mm: (H', W') the model's depth rendered alone at its label pose,
            0 where it is absent, on a canvas that holds the (H, W) image with its
            top-left pixel at ``origin`` (x, y); H' ≥ H + y, W' ≥ W + x.
        measured_depth_mm: (H, W) the image's depth as stored (0 = no measurement).
        K: (3, 3) intrinsics of the image, pixels.
        origin: the image's top-left pixel in canvas coordinates.
        delta_mm: visibility tolerance.
    """
    measured = np.asarray(measured_depth_mm, dtype=np.float64)
    canvas = np.asarray(model_depth_mm, dtype=np.float64)
    h, w = measured.shape
    x0, y0 = origin
    if x0 < 0 or y0 < 0 or canvas.shape[0] < y0 + h or canvas.shape[1] < x0 + w:
        raise ValueError(f"a {canvas.shape} canvas cannot hold a {(h, w)} image at {origin}")
    model = canvas[y0:y0 + h, x0:x0 + w]
    d_model, d_measured = distance_image(model, K), distance_image(measured, K)
    mask = d_model > 0
    visib = mask & ((d_model - d_measured <= delta_mm) | (d_measured == 0))
    px_all, px_visib = int((canvas > 0).sum()), int(visib.sum())
    record = {
        "bbox_obj": bbox_xywh(canvas > 0, (-x0, -y0)) if px_visib else list(NO_BBOX),
        "bbox_visib": bbox_xywh(visib),
        "px_count_all": px_all,
        "px_count_valid": int((mask & (d_measured > 0)).sum()),
        "px_count_visib": px_visib,
        "visib_fract": px_visib / px_all if px_all else 0.0,
    }
    return LabelGtInfo(mask=mask, mask_visib=visib, record=record)


def canvas_margins(model: ObjectModel, K: np.ndarray, size: tuple[int, int], T_cam_obj: np.ndarray) -> tuple[int, int, int, int]:
    """Pixels (left, top, right, bottom) to add around a (W, H) image so the model's whole silhouette fits; each at most W or H.

    The silhouette lies inside the projection of the model's vertices when all
    are in front of the camera; otherwise the canvas takes its largest size.
    """
    w, h = size
    pts = transform_points(T_cam_obj, model.vertices)
    if (pts[:, 2] <= _MIN_Z_M).any():
        return w, h, w, h
    uv = (pts @ np.asarray(K, dtype=np.float64).T)[:, :2] / pts[:, 2:3]
    (u0, v0), (u1, v1) = uv.min(0), uv.max(0)

    def grow(beyond: float, limit: int) -> int:  # one pixel more than the projection reaches past the border
        return int(min(max(math.ceil(beyond) + 1, 0), limit)) if beyond > 0 else 0

    return grow(-u0, w), grow(-v0, h), grow(u1 - (w - 1), w), grow(v1 - (h - 1), h)


def render_label_depth(renderer: Renderer, model: ObjectModel, K: np.ndarray, size: tuple[int, int], T_cam_obj: np.ndarray) -> tuple[np.ndarray, tuple[int, int]]:
    """(the model's depth (H', W') float32 millimetres alone at ``T_cam_obj`` (4, 4) metres, origin (x, y) of the (W, H) image in it).

    The canvas is the image grown by :func:`canvas_margins`, with the principal
    point shifted by the same amount, so its pixels inside the image are the
    image's own pixel grid.
    """
    left, top, right, bottom = canvas_margins(model, K, size, T_cam_obj)
    K_canvas = np.array(K, dtype=np.float64)
    K_canvas[0, 2] += left
    K_canvas[1, 2] += top
    canvas_size = (size[0] + left + right, size[1] + top + bottom)
    depth_m = renderer.render(K_canvas, canvas_size, [(model, T_cam_obj)], colour=False).depth
    return depth_m * np.float32(MM_PER_M), (left, top)
