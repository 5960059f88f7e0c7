"""A contact sheet of a BOP dataset: saved frames with every label's outline and object name, for checking labels by eye."""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np

from selfpose.data.bop import DEFAULT_SPLIT, MASK_VISIB_DIR, DatasetError, dataset_scenes, mask_stem, object_names, read_image, read_mask, read_scene_camera, read_scene_gt
from selfpose.render.outlines import outline_overlay, tile_images


def sample_images(root: str | Path, count: int, split: str = DEFAULT_SPLIT) -> list[tuple[Path, int]]:
    """Up to ``count`` (scene folder, image id) pairs spread evenly over all images of ``split``, in dataset order."""
    if count < 1:
        raise ValueError(f"count must be >= 1, got {count}")
    images = [(scene, image_id) for scene in dataset_scenes(root, split) for image_id in read_scene_camera(scene)]
    if not images:
        return []
    picks = np.unique(np.round(np.linspace(0, len(images) - 1, min(count, len(images)))).astype(int))
    return [images[i] for i in picks]


def contact_sheet(root: str | Path, count: int = 12, columns: int = 4, tile_width: int = 320, split: str = DEFAULT_SPLIT) -> np.ndarray:
    """(rows·h, columns·tile_width, 3) uint8: ``count`` frames of the dataset, each with its labels' outlines and names.

    Each tile is a frame scaled to ``tile_width`` pixels wide, with the outer
    contour of every label's visible mask (``mask_visib``, or the full ``mask``
    where a dataset has no visible masks) in a colour of its own, the object's
    name at the mask's centre and "scene S image I" in the corner.

    Raises:
        DatasetError: ``root`` is not a BOP dataset, or ``split`` holds no finished image.
    """
    if tile_width < 16:
        raise ValueError(f"tile_width must be >= 16 pixels, got {tile_width}")
    names = object_names(root)
    picks = sample_images(root, count, split)
    if not picks:
        raise DatasetError(f"{Path(root) / split} holds no finished scene with images")
    tiles = []
    for scene, image_id in picks:
        rgb, _, _ = read_image(scene, image_id)
        labels = read_scene_gt(scene).get(image_id, [])
        visible = (scene / MASK_VISIB_DIR / f"{mask_stem(image_id, 0)}.png").is_file()
        masks = [read_mask(scene, image_id, k, visible=visible) for k in range(len(labels))]
        h, w = rgb.shape[:2]
        size = (tile_width, max(1, round(h * tile_width / w)))
        rgb = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        masks = [cv2.resize(m.astype(np.uint8), size, interpolation=cv2.INTER_NEAREST) > 0 for m in masks]
        text = [names.get(label["obj_id"], f"obj_{label['obj_id']:06d}") for label in labels]
        tiles.append(outline_overlay(rgb, masks, text, caption=f"scene {int(scene.name)} image {image_id}"))
    return tile_images(tiles, columns)
