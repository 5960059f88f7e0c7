"""An object's look learned from the robot's labels: one colour per vertex, from the views its poses were labelled in.

An object imported without its texture (:func:`selfpose.objects.importer.import_model`
``untextured``) has a catalog look of one plain colour, so the synthetic images
the networks learn from show it grey while the robot sees it yellow. Its
collected labels say where each vertex was in each image, so the images give
its colours:

- a label at least ``min_visible`` visible shows a vertex when the label's pose,
  rendered, has the vertex on its own surface there (rendered depth within
  ``surface_m`` of the vertex's: the rest of the object hides the others), the
  vertex faces the camera (cosine of its normal with the ray at least
  ``facing``), falls inside the label's visible mask at least ``edge_px`` from
  its border (background bleeds into the edge), and the measured depth agrees
  (within ``depth_m``: nothing stands in front of it that the mask missed);
- each such vertex gives one sample, the image's colour divided by the shading
  the renderer puts on the plain albedo at that pixel (in linear light:
  observed / rendered × albedo), so that the learned colour is an albedo which
  the renderer's randomized lights shade again;
- a vertex's colour is the per-channel median of its samples (a highlight or
  a label a few millimetres off moves few of them); a vertex no label showed
  (the side on the table) takes its nearest seen vertex's colour.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from scipy.ndimage import binary_erosion
from scipy.spatial import cKDTree

from selfpose.data.bop import read_image, read_mask
from selfpose.data.collected import label_records
from selfpose.objects.model import ObjectModel


@dataclass(frozen=True)
class LookSettings:
    """Which labelled pixels a vertex's colour is taken from (see the module docstring)."""

    min_visible: float = 0.3  # a label's visible share at least this
    surface_m: float = 0.004  # rendered depth within this of the vertex's own: not hidden by the object itself
    depth_m: float = 0.01  # measured depth within this of the vertex's: not hidden by something else
    facing: float = 0.25  # cosine of the vertex normal with the ray to the camera at least this (no grazing views)
    edge_px: int = 2  # mask eroded by this many pixels
    min_shading: float = 0.03  # rendered linear intensity below this (a shadowed side) gives no sample
    max_labels: int = 400  # at most this many labels, spread evenly over the collection
    min_seen: float = 0.2  # refused when fewer than this share of vertices is seen


@dataclass(frozen=True)
class Look:
    """A learned look: (V, 3) uint8 sRGB vertex colours and what they came from."""

    vertex_colors: np.ndarray
    labels: int  # labels that gave samples
    samples: int  # vertex samples in all
    seen: float  # share of vertices with at least one sample

    def about(self) -> dict:
        return {"labels": self.labels, "samples": self.samples, "seen": round(self.seen, 4)}


def learn_look(model: ObjectModel, scenes: Sequence[str | Path], renderer, settings: LookSettings = LookSettings()) -> Look:
    """``model``'s vertex colours from its labels in the collected ``scenes`` (BOP scene folders); ValueError when too little of it was seen.

    ``renderer``: a :class:`~selfpose.render.renderer.Renderer` (the plain look is rendered at each label's pose).
    """
    records = [r for r in label_records(scenes, model.name) if r.visib_fract >= settings.min_visible]
    if len(records) > settings.max_labels:
        records = [records[k] for k in np.linspace(0, len(records) - 1, settings.max_labels).round().astype(int)]
    if not records:
        raise ValueError(f"no label of {model.name} at least {settings.min_visible:.0%} visible: no view to learn its look from")
    albedo = _linear(model.catalog.vertex_colors.astype(np.float64).mean(0)) if model.catalog.vertex_colors is not None else np.full(3, 0.35)
    vertices = model.vertices.astype(np.float64)
    normals = model.normals.astype(np.float64)
    index, colour = [], []
    used = 0
    for rec in records:
        rgb, depth, K = read_image(rec.scene, rec.image_id)
        h, w = depth.shape
        mask = read_mask(rec.scene, rec.image_id, rec.index, visible=True)
        if settings.edge_px > 0:  # (0 iterations would erode until nothing changes)
            mask = binary_erosion(mask, iterations=settings.edge_px)
        rendered = renderer.render(K, (w, h), [(model, rec.T_cam_obj)])
        p = vertices @ rec.T_cam_obj[:3, :3].T + rec.T_cam_obj[:3, 3]
        n = normals @ rec.T_cam_obj[:3, :3].T
        z = p[:, 2]
        ok = z > 1e-3
        u = np.full(len(p), -1)
        v = np.full(len(p), -1)
        u[ok] = np.rint(K[0, 0] * p[ok, 0] / z[ok] + K[0, 2]).astype(int)
        v[ok] = np.rint(K[1, 1] * p[ok, 1] / z[ok] + K[1, 2]).astype(int)
        ok &= (u >= 0) & (u < w) & (v >= 0) & (v < h)
        ok &= -(n * p).sum(1) >= settings.facing * np.linalg.norm(p, axis=1)
        k = np.flatnonzero(ok)
        uu, vv = u[k], v[k]
        keep = mask[vv, uu] & (np.abs(rendered.depth[vv, uu] - z[k]) <= settings.surface_m) & (np.abs(depth[vv, uu] - z[k]) <= settings.depth_m)
        shade = _linear(rendered.rgb[vv, uu].astype(np.float64))
        keep &= shade.mean(1) >= settings.min_shading
        if not keep.any():
            continue
        used += 1
        index.append(k[keep])
        colour.append(_linear(rgb[vv[keep], uu[keep]].astype(np.float64)) / shade[keep] * albedo)
    seen = np.zeros(len(vertices), bool)
    out = np.zeros((len(vertices), 3))
    if index:
        idx, col = np.concatenate(index), np.concatenate(colour)
        order = np.argsort(idx, kind="stable")
        idx, col = idx[order], col[order]
        starts = np.flatnonzero(np.r_[True, idx[1:] != idx[:-1]])
        for a, b in zip(starts, np.r_[starts[1:], len(idx)]):
            out[idx[a]] = np.median(col[a:b], axis=0)
        seen[idx[starts]] = True
    share = float(seen.mean())
    if share < settings.min_seen:
        raise ValueError(f"the labels of {model.name} show {share:.0%} of its surface (at least {settings.min_seen:.0%} needed) to learn its look from")
    if not seen.all():  # unseen vertices: their nearest seen neighbour's colour
        _, nearest = cKDTree(vertices[seen]).query(vertices[~seen])
        out[~seen] = out[seen][nearest]
    return Look(_srgb(out), labels=used, samples=int(sum(len(i) for i in index)), seen=share)


def _linear(srgb: np.ndarray) -> np.ndarray:
    """sRGB 0–255 → linear 0–1 (the transfer function the renderer's shader applies)."""
    c = np.asarray(srgb, dtype=np.float64) / 255.0
    return np.where(c <= 0.04045, c / 12.92, ((c + 0.055) / 1.055) ** 2.4)


def _srgb(linear: np.ndarray) -> np.ndarray:
    """Linear 0–1 → sRGB 0–255 uint8 (clipped)."""
    c = np.clip(linear, 0.0, 1.0)
    c = np.where(c <= 0.0031308, 12.92 * c, 1.055 * c ** (1.0 / 2.4) - 0.055)
    return np.clip(np.rint(255.0 * c), 0, 255).astype(np.uint8)
