"""Depth codebooks: the rendered depth of an object over the rotation grid, for the RGB-D particle filter.

Entry ``g`` holds the clean rendering's depth at rotation ``grid.rotations(g)``
in the object's RoI camera (:class:`~selfpose.perception.roi.RoiCamera`),
as offsets from the object centre's depth (metres, NaN where the object is not
drawn), subsampled to ``cells × cells`` RoI pixels. Comparing a particle's
observed RoI depth (minus its z) with the entries of its best rotations is a
rendered-depth comparison without a render per particle: the renders were made
once, like the colour codebook's. In-plane entries are the viewpoint's depth
image turned about the RoI centre (exact on the optical axis, as for codes).

A depth codebook depends only on the model, the grid and the RoI camera, not
on network weights, so fine-tuning leaves it valid. Cached under
``<cache>/depth_codebooks/``.
"""

from __future__ import annotations

import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np

from selfpose.cache import atomic_write_bytes, resolve_cache_dir
from selfpose.objects.model import ObjectModel
from selfpose.perception.roi import CLEAN_LIGHTING, RoiCamera
from selfpose.perception.rotation_grid import RotationGrid

DEFAULT_CELLS = 16


@dataclass
class DepthCodebook:
    """Depth offsets (grid.size, cells²) float16, metres from the centre's depth, NaN off the object."""

    grid: RotationGrid
    offsets: np.ndarray
    cells: int
    camera: RoiCamera

    def sample_indices(self) -> np.ndarray:
        """RoI pixel indices (cells²,) into a flattened (S, S) RoI that the entries were taken at."""
        idx = _cell_pixels(self.camera.size, self.cells)
        return (idx[:, None] * self.camera.size + idx[None, :]).ravel()


def _cell_pixels(size: int, cells: int) -> np.ndarray:
    """The RoI pixel rows (= columns) sampled: the centres of ``cells`` equal bands of ``size`` pixels."""
    return ((np.arange(cells) + 0.5) * size / cells).astype(np.int64)


def build_depth_codebook(model: ObjectModel, camera: RoiCamera, grid: RotationGrid, cells: int = DEFAULT_CELLS, renderer=None) -> DepthCodebook:
    """Render every viewpoint's depth, turn it in-plane, subsample: the object's depth codebook."""
    from selfpose.render.renderer import Renderer

    own = renderer is None
    renderer = renderer or Renderer()
    try:
        out = renderer.render_batch(model, camera.K, camera.size, camera.on_axis(grid.view_rotations()), CLEAN_LIGHTING)
    finally:
        if own:
            renderer.release()
    depth = np.where(out.mask > 0, out.depth - camera.render_depth, np.nan).astype(np.float32)
    s = camera.size
    c = (s - 1) / 2.0
    rows = _cell_pixels(s, cells)
    n_ip = grid.shape[2]
    offsets = np.empty((grid.n_views, n_ip, cells, cells), np.float16)
    filled = np.nan_to_num(depth, nan=-1e3)  # a value no object has, so nearest sampling keeps "empty" apart
    for k in range(n_ip):
        M = cv2.getRotationMatrix2D((c, c), -np.degrees(k * grid.step), 1.0)  # as codebook.rotate_in_plane
        for v in range(grid.n_views):
            turned = cv2.warpAffine(filled[v], M, (s, s), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=-1e3)
            cell = turned[np.ix_(rows, rows)]
            offsets[v, k] = np.where(cell < -1e2, np.nan, cell)
    return DepthCodebook(grid=grid, offsets=offsets.reshape(grid.size, cells * cells), cells=cells, camera=camera)


def depth_codebook_path(cache_dir, model: ObjectModel, camera: RoiCamera, grid: RotationGrid, cells: int) -> Path:
    tag = f"{camera.size}px-{camera.side_m * 1000:.1f}mm-{camera.render_depth * 1000:.0f}mm-{grid.step_deg:g}deg-{cells}"
    return resolve_cache_dir(cache_dir) / "depth_codebooks" / f"{model.name}-{model.short_hash}-{tag}.npz"


def cached_depth_codebook(model: ObjectModel, camera: RoiCamera, grid: RotationGrid, cells: int = DEFAULT_CELLS, cache_dir=None, renderer=None) -> DepthCodebook:
    """The depth codebook from the cache, built and stored first if missing or damaged."""
    path = depth_codebook_path(cache_dir, model, camera, grid, cells)
    if path.exists():
        try:
            with np.load(path) as z:
                offsets = z["offsets"]
            if offsets.shape == (grid.size, cells * cells):
                return DepthCodebook(grid, offsets, cells, camera)
        except (OSError, ValueError, KeyError):
            pass  # damaged: rebuild
    book = build_depth_codebook(model, camera, grid, cells, renderer=renderer)
    buf = io.BytesIO()
    np.savez(buf, offsets=book.offsets)
    atomic_write_bytes(path, buf.getvalue())
    return book
