"""Instance outlines over an image, and a grid of equally sized images: how labels are looked at.

An outline is the outer contour of one instance's mask, drawn in that
instance's colour over the dimmed image, with its name at the mask's centre.
The palette cycles by instance index, so neighbours in one image differ.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import cv2
import numpy as np

#: Colours (RGB) for instance outlines, cycled by instance index.
PALETTE = np.array([
    (230, 25, 75), (60, 180, 75), (255, 225, 25), (0, 130, 200), (245, 130, 48), (145, 30, 180),
    (70, 240, 240), (240, 50, 230), (210, 245, 60), (250, 190, 212), (0, 128, 128), (220, 190, 255),
], dtype=np.uint8)
DIM = 0.75  # the image's brightness under the drawing
_REFERENCE_WIDTH_PX = 640  # text and lines are sized for this image width and scale with it
_MAX_LABEL_SHIFTS = 8


def instance_colour(index: int) -> tuple[int, int, int]:
    """The RGB outline colour of the ``index``-th instance (0-based)."""
    return tuple(int(c) for c in PALETTE[index % len(PALETTE)])


def outline_overlay(rgb: np.ndarray, masks: Sequence[np.ndarray], labels: Sequence[str], caption: str = "") -> np.ndarray:
    """(H, W, 3) uint8: ``rgb`` (H, W, 3) uint8 dimmed, each mask's outer contour and label drawn on it.

    ``masks`` are (H, W) bool, one per instance, outlined in :func:`instance_colour`
    of their index; ``labels`` name them (drawn at the mask's centroid; an empty
    mask gets neither outline nor label). ``caption`` goes in the top-left corner.
    """
    rgb = np.asarray(rgb)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if len(masks) != len(labels):
        raise ValueError(f"{len(masks)} masks for {len(labels)} labels")
    out = (rgb.astype(np.float32) * DIM).astype(np.uint8)
    h, w = rgb.shape[:2]
    scale = max(0.3, 0.5 * w / _REFERENCE_WIDTH_PX)
    thick = max(1, round(2 * w / _REFERENCE_WIDTH_PX))
    names = []
    for k, (mask, label) in enumerate(zip(masks, labels)):
        mask = np.asarray(mask, dtype=bool)
        if mask.shape != (h, w):
            raise ValueError(f"mask {k} is {mask.shape}, the image {(h, w)}")
        if not mask.any():
            continue
        contours, _ = cv2.findContours(mask.astype(np.uint8), cv2.RETR_EXTERNAL, cv2.CHAIN_APPROX_NONE)
        cv2.drawContours(out, contours, -1, instance_colour(k), thick, lineType=cv2.LINE_AA)
        vs, us = np.nonzero(mask)
        names.append((label, (int(us.mean()), int(vs.mean())), instance_colour(k)))
    taken: list[tuple[int, int, int, int]] = []
    for label, (u, v), colour in names:  # labels last: no neighbour's outline crosses them
        (tw, th), _ = cv2.getTextSize(label, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)
        x, y = u - tw // 2, v
        for _ in range(_MAX_LABEL_SHIFTS):  # move down past labels already drawn (neighbours' centres can be close)
            box = (x, y - th, x + tw, y + 2)
            if not any(box[0] < b[2] and b[0] < box[2] and box[1] < b[3] and b[1] < box[3] for b in taken):
                break
            y += th + 3
        taken.append((x, y - th, x + tw, y + 2))
        _text(out, label, (x, y), scale, colour)
    if caption:
        _text(out, caption, (4, 4 + cv2.getTextSize(caption, cv2.FONT_HERSHEY_SIMPLEX, scale, 1)[0][1]), scale, (255, 255, 255))
    return out


def _text(image: np.ndarray, text: str, org: tuple[int, int], scale: float, colour: tuple[int, int, int]) -> None:
    cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, (0, 0, 0), 3, cv2.LINE_AA)  # dark rim: readable on any colour
    cv2.putText(image, text, org, cv2.FONT_HERSHEY_SIMPLEX, scale, colour, 1, cv2.LINE_AA)


def tile_images(images: Sequence[np.ndarray], columns: int) -> np.ndarray:
    """Tile equally sized (H, W, 3) uint8 images row by row into one (rows·H, min(columns, N)·W, 3) grid; empty cells black."""
    if not images:
        raise ValueError("no images to tile")
    if columns < 1:
        raise ValueError(f"columns must be >= 1, got {columns}")
    h, w = images[0].shape[:2]
    if any(img.shape != images[0].shape for img in images):
        raise ValueError("images to tile must all have the same shape")
    rows, cols = math.ceil(len(images) / columns), min(columns, len(images))
    sheet = np.zeros((rows * h, cols * w, 3), np.uint8)
    for k, img in enumerate(images):
        r, c = divmod(k, columns)
        sheet[r * h:(r + 1) * h, c * w:(c + 1) * w] = img
    return sheet
