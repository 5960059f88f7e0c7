"""Hough voting for object centres, as in PoseCNN.

Every pixel labelled with an object class carries a predicted unit vector
pointing towards that object's centre in the image. Each pixel casts a ray
along its vector; rays of one object meet at its centre, so peaks of the ray
accumulator are centre candidates. A candidate's inliers (pixels whose vector
points at it within an angle) give the instance mask and box; a least-squares
intersection of the inlier rays, each weighted by 1/d² (d: its distance from
the peak, so that a ray counts by its angle error, not by how far it travels),
refines the centre below a pixel.
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass

import numpy as np


@dataclass(frozen=True)
class Detection:
    """One detected object instance.

    Attributes:
        label: class index (1-based; 0 is background).
        center: (u, v) image coordinates of the object centre, pixels.
        box: (u_min, v_min, u_max, v_max) of the inlier pixels, pixels (inclusive).
        score: share of the class's pixels that vote for this centre, in [0, 1]
            (scaled by how many pixels voted, see :func:`hough_voting`).
        mask: (H, W) bool instance mask (the inlier pixels).
        depth: predicted depth of the centre in metres (median over inliers), or NaN.
        votes: number of inlier pixels.
    """

    label: int
    center: tuple[float, float]
    box: tuple[int, int, int, int]
    score: float
    mask: np.ndarray
    depth: float
    votes: int


def _accumulate(points: np.ndarray, dirs: np.ndarray, shape: tuple[int, int], max_len: float, step: float) -> np.ndarray:
    """Count rays (N, 2)+(N, 2) crossing each pixel of an (H, W) grid, sampled every ``step`` px.

    A ray is sampled only up to where it leaves the grid (the rays are taken in groups of
    similar length): no sample beyond can fall on a cell, so the counts are those of
    sampling every ray to ``max_len``.
    """
    h, w = shape
    ts = np.arange(step, max_len, step)
    # how far each ray can run before it leaves the cells' span [-0.5, size - 0.5] on either axis (a margin for rounding)
    with np.errstate(divide="ignore", invalid="ignore"):
        exits = [np.where(d > 0, (size - 0.5 + 1e-6 - p) / d, np.where(d < 0, (-0.5 - 1e-6 - p) / d, np.inf))
                 for p, d, size in ((points[:, 0], dirs[:, 0], w), (points[:, 1], dirs[:, 1], h))]
    reach = np.minimum(*exits)
    order = np.argsort(reach)
    counts = np.minimum(np.searchsorted(ts, reach[order], side="right") + 1, len(ts))  # samples each ray needs, one to spare
    # each coordinate apart, as columns in the rays' order: p + d·t is the same sum either way, on (group, samples)
    # arrays that stay in cache (128 rays of a few hundred samples: measured fastest)
    pu, pv, du, dv = (np.ascontiguousarray(a[order])[:, None] for a in (points[:, 0], points[:, 1], dirs[:, 0], dirs[:, 1]))
    group = 128
    hits = [np.zeros(0, np.intp)]
    for s in range(0, len(order), group):
        n_ts = int(counts[s : s + group].max())
        if n_ts == 0:  # no sample at all (max_len ≤ step)
            continue
        t = ts[:n_ts]
        rows = slice(s, s + group)
        u = np.rint(pu[rows] + du[rows] * t)
        v = np.rint(pv[rows] + dv[rows] * t)
        cells = v * w + u  # whole numbers, exact in float64
        cells[~((u >= 0) & (u < w) & (v >= 0) & (v < h))] = -1
        if 2 * step <= np.sqrt(2):  # samples two apart may share a cell: sort to find the repeats
            cells = np.sort(cells, axis=1)
        # else only consecutive samples can share a cell (a cell's diagonal is √2 px), so no sort is needed
        # Each ray counts once per cell even when two samples fall into it.
        keep = cells >= 0
        keep[:, 1:] &= cells[:, 1:] != cells[:, :-1]
        hits.append(cells[keep].astype(np.intp))
    # one count over every group's cells (a count per group would sum the whole grid each time)
    return np.bincount(np.concatenate(hits), minlength=h * w).astype(np.float64).reshape(h, w)


def intersect_rays(points: np.ndarray, dirs: np.ndarray, weights: np.ndarray | None = None) -> np.ndarray:
    """Weighted least-squares point (2,) closest to the lines through points (N, 2) along unit dirs (N, 2)."""
    # Minimise Σ w |(I − n nᵀ)(c − p)|²  →  (Σ w (I − n nᵀ)) c = Σ w (I − n nᵀ) p
    P = np.eye(2)[None] - dirs[:, :, None] * dirs[:, None, :]
    if weights is not None:
        P = P * np.asarray(weights, dtype=np.float64)[:, None, None]
    A = P.sum(0)
    b = np.einsum("nij,nj->i", P, points)
    return np.linalg.solve(A, b)


def hough_voting(
    labels: np.ndarray,
    directions: np.ndarray,
    depth: np.ndarray | None = None,
    *,
    num_classes: int | None = None,
    inlier_cos: float = 0.9,
    min_votes: int = 20,
    min_score: float = 0.1,
    max_instances: int = 1,
    stride: int = 1,
    step: float = 1.0,
    margin: float = 0.25,
    seeds: Mapping[int, tuple[float, float]] | None = None,
) -> list[Detection]:
    """Detect object instances from a label map and a centre-direction field.

    Args:
        labels: (H, W) int class per pixel, 0 = background.
        directions: (H, W, 2) unit vectors (du, dv) from each pixel towards its object's centre.
        depth: (H, W) predicted centre depth in metres per pixel, optional.
        num_classes: classes to consider are 1..num_classes (default: all present).
        inlier_cos: a pixel is an inlier of a centre if cos(angle(direction, centre − pixel)) ≥ this.
        min_votes: fewest inlier pixels for a detection.
        min_score: smallest score for a detection.
        max_instances: most instances per class (peaks are taken greedily; inliers of a
            found instance stop voting for the next).
        stride: vote with every ``stride``-th pixel in each direction (speed).
        step: sampling step along each ray, pixels.
        margin: the accumulator extends this share of the image's width and height beyond
            each border, so that objects cut by the border keep centres outside the image.
        seeds: per class, where its centre is expected (u, v) in pixels, e.g. a tracked pose's
            projected origin: the class's first instance takes it as its peak instead of the
            accumulator's (the costly part) when its inliers' rays meet within
            ``SEED_RADIUS_PX`` of it and it has the votes and score a peak needs; otherwise the
            class is voted for as without a seed.

    Returns:
        Detections sorted by class, then score (highest first).
    """
    labels = np.asarray(labels)
    directions = np.asarray(directions, dtype=np.float64)
    h, w = labels.shape
    mu, mv = int(round(margin * w)), int(round(margin * h))
    max_len = float(np.hypot(h + 2 * mv, w + 2 * mu))
    classes = range(1, num_classes + 1) if num_classes is not None else [int(c) for c in np.unique(labels) if c > 0]
    vv, uu = np.mgrid[0:h, 0:w]
    flat_u, flat_v, flat_dirs = uu.reshape(-1), vv.reshape(-1), directions.reshape(-1, 2)
    detections: list[Detection] = []
    for c in classes:
        member = labels == c
        if member.sum() < min_votes:
            continue
        remaining = member.copy()
        for k in range(max_instances):
            seeded = _seeded(remaining, member, directions, flat_dirs, flat_u, flat_v, seeds.get(c), inlier_cos, min_votes, min_score) \
                if seeds is not None and k == 0 and c in seeds else None
            if seeded is not None:
                centre, inl = seeded
                detections.append(_detection(c, centre, inl, member, uu, vv, depth))
                remaining &= ~inl
                continue
            sel = remaining.copy()
            if stride > 1:
                sub = np.zeros_like(sel)
                sub[::stride, ::stride] = True
                sel &= sub
            pts = np.stack([uu[sel], vv[sel]], axis=1).astype(np.float64)
            dirs = directions[sel]
            norm = np.linalg.norm(dirs, axis=1, keepdims=True)
            good = norm[:, 0] > 1e-6
            pts, dirs = pts[good], dirs[good] / norm[good]
            if len(pts) < max(min_votes // max(stride * stride, 1), 3):
                break
            acc = _accumulate(pts + [mu, mv], dirs, (h + 2 * mv, w + 2 * mu), max_len, step)
            peak = np.unravel_index(int(np.argmax(acc)), acc.shape)
            centre = np.array([peak[1] - mu, peak[0] - mv], dtype=np.float64)
            # Inliers over all remaining class pixels (not just the voting subset).
            centre, inl, _ = _refined_inliers(remaining, directions, flat_dirs, flat_u, flat_v, centre, inlier_cos)
            if not _enough(inl, member, min_votes, min_score):
                break
            detections.append(_detection(c, centre, inl, member, uu, vv, depth))
            remaining &= ~inl
    detections.sort(key=lambda d: (d.label, -d.score))
    return detections


SEED_RADIUS_PX = 3.0  # the farthest a peak moves by the least-squares intersection of its inliers' rays


def _refined_inliers(remaining, directions, flat_dirs, flat_u, flat_v, centre, inlier_cos) -> tuple[np.ndarray, np.ndarray, bool]:
    """(centre, inliers, met) around a peak: the least-squares intersection of its inliers' rays replaces it when within
    :data:`SEED_RADIUS_PX` (``met``), and the inliers of that centre, their main components."""
    uu, vv = flat_u.reshape(remaining.shape), flat_v.reshape(remaining.shape)
    inl = _inliers(remaining, flat_dirs, flat_u, flat_v, centre, inlier_cos)
    met = False
    if inl.sum() >= 3:
        ip = np.stack([uu[inl], vv[inl]], axis=1).astype(np.float64)
        idirs = directions[inl]
        idirs = idirs / np.maximum(np.linalg.norm(idirs, axis=1, keepdims=True), 1e-12)
        # A direction error ε moves a ray by d·ε at distance d from the centre:
        # weigh rays by 1/d² so that each counts by its angle, not its distance.
        d2 = np.maximum(((ip - centre) ** 2).sum(1), 4.0)
        try:
            refined = intersect_rays(ip, idirs, 1.0 / d2)
            if np.all(np.isfinite(refined)) and np.linalg.norm(refined - centre) < SEED_RADIUS_PX:
                centre, met = refined, True
                inl = _inliers(remaining, flat_dirs, flat_u, flat_v, centre, inlier_cos)
        except np.linalg.LinAlgError:
            pass  # parallel rays: keep the peak
    return centre, _main_components(inl), met


def _enough(inl: np.ndarray, member: np.ndarray, min_votes: int, min_score: float) -> bool:
    votes = int(inl.sum())
    return votes >= min_votes and votes / max(int(member.sum()), 1) >= min_score


def _seeded(remaining, member, directions, flat_dirs, flat_u, flat_v, seed, inlier_cos, min_votes, min_score):
    """(centre, inliers) of a class's instance at its seed, or None where the seed is no peak (its inliers' rays meet
    elsewhere, or too few point at it)."""
    centre, inl, met = _refined_inliers(remaining, directions, flat_dirs, flat_u, flat_v, np.asarray(seed, dtype=np.float64), inlier_cos)
    return (centre, inl) if met and _enough(inl, member, min_votes, min_score) else None


def _detection(c: int, centre: np.ndarray, inl: np.ndarray, member: np.ndarray, uu, vv, depth) -> Detection:
    votes = int(inl.sum())
    us, vs = uu[inl], vv[inl]
    return Detection(label=int(c), center=(float(centre[0]), float(centre[1])), box=(int(us.min()), int(vs.min()), int(us.max()), int(vs.max())),
                     score=float(votes / max(int(member.sum()), 1)), mask=inl, depth=float(np.median(depth[inl])) if depth is not None else float("nan"),
                     votes=votes)


def _main_components(mask: np.ndarray, keep_share: float = 0.2) -> np.ndarray:
    """The largest 8-connected component of ``mask`` and any other at least ``keep_share`` of its size.

    Stray pixels that happen to point at a centre (far away, on another object)
    would otherwise stretch the box and mask of a detection.
    """
    import cv2

    n, comp, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    if n <= 2:
        return mask
    areas = stats[1:, cv2.CC_STAT_AREA]
    keep = 1 + np.flatnonzero(areas >= keep_share * areas.max())
    return np.isin(comp, keep)


def _inliers(member, directions, uu, vv, centre, inlier_cos) -> np.ndarray:
    """The pixels of ``member`` (H, W) bool whose direction (H·W, 2) points at ``centre`` within the angle; ``uu``, ``vv`` (H·W,) their columns and rows."""
    idx = np.flatnonzero(member)  # only the member pixels: the same values per pixel as over the whole grid
    dirs = directions[idx]
    to_c = np.stack([centre[0] - uu[idx], centre[1] - vv[idx]], axis=-1)
    dist = np.linalg.norm(to_c, axis=-1)
    dn = np.linalg.norm(dirs, axis=-1)
    cos = (to_c * dirs).sum(-1) / np.maximum(dist * dn, 1e-12)
    out = np.zeros(member.shape, dtype=bool)
    # Pixels at the centre itself have no direction to agree with: count them in.
    out.flat[idx] = (cos >= inlier_cos) | (dist < 1.0)
    return out


def centre_direction_field(instance_mask: np.ndarray, centres: dict[int, tuple[float, float]]) -> np.ndarray:
    """Ground-truth training target: (H, W, 2) unit vectors from each pixel of instance i to ``centres[i]``.

    Pixels outside every listed instance get (0, 0).
    """
    h, w = instance_mask.shape
    vv, uu = np.mgrid[0:h, 0:w].astype(np.float64)
    field = np.zeros((h, w, 2))
    for inst, (cu, cv) in centres.items():
        m = instance_mask == inst
        d = np.stack([cu - uu[m], cv - vv[m]], axis=-1)
        n = np.linalg.norm(d, axis=-1, keepdims=True)
        field[m] = np.where(n > 1e-9, d / np.maximum(n, 1e-9), 0.0)
    return field
