"""Perception metrics against labelled images: segmentation F1, detection rate, rotation retrieval.

Inputs are ground-truth labels (synthetic scenes, or the oracle in
simulation) and the networks' outputs; nothing here feeds back into the pipeline.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field

import numpy as np

from selfpose.perception.hough import Detection


@dataclass
class SegmentationScore:
    """Pixel counts accumulated over a set of images, per class (index 0 = background)."""

    classes: list[str]
    tp: np.ndarray = field(default=None)  # type: ignore[assignment]
    fp: np.ndarray = field(default=None)  # type: ignore[assignment]
    fn: np.ndarray = field(default=None)  # type: ignore[assignment]
    per_image: list[np.ndarray] = field(default_factory=list)  # (3, C + 1) tp, fp, fn of every image added, for intervals
    groups: list[int | None] = field(default_factory=list)  # per image added, the scene it shows (None: unknown), for intervals

    def __post_init__(self) -> None:
        n = len(self.classes) + 1
        self.tp = np.zeros(n, np.int64) if self.tp is None else self.tp
        self.fp = np.zeros(n, np.int64) if self.fp is None else self.fp
        self.fn = np.zeros(n, np.int64) if self.fn is None else self.fn

    def add(self, predicted: np.ndarray, truth: np.ndarray, group: int | None = None) -> None:
        """Accumulate one image's (H, W) predicted and true class maps; ``group``: the scene it is a view of, where known."""
        n = len(self.classes) + 1
        conf = np.bincount(truth.ravel().astype(np.int64) * n + predicted.ravel().astype(np.int64), minlength=n * n).reshape(n, n)
        tp = np.diag(conf)
        fp, fn = conf.sum(0) - tp, conf.sum(1) - tp
        self.tp += tp
        self.fp += fp
        self.fn += fn
        self.per_image.append(np.stack([tp, fp, fn]))
        self.groups.append(group)

    @property
    def scenes(self) -> int | None:
        """How many scenes the images show (None where an image's scene is unknown)."""
        return None if None in self.groups else len(set(self.groups))

    def f1(self) -> dict[str, float]:
        """Per-object F1 = 2TP / (2TP + FP + FN) over all accumulated pixels (objects that never appear: NaN)."""
        out = {}
        for i, name in enumerate(self.classes, start=1):
            denom = 2 * self.tp[i] + self.fp[i] + self.fn[i]
            out[name] = float(2 * self.tp[i] / denom) if self.tp[i] + self.fn[i] > 0 else float("nan")
        return out

    def mean_f1(self) -> float:
        vals = [v for v in self.f1().values() if np.isfinite(v)]
        return float(np.mean(vals)) if vals else float("nan")


def _f1_of_counts(counts: np.ndarray) -> np.ndarray:
    """Per-object F1 (…, C) from summed counts (…, 3, C + 1) (tp, fp, fn; index 0 background); NaN where an object never appears."""
    tp, fp, fn = counts[..., 0, 1:], counts[..., 1, 1:], counts[..., 2, 1:]
    with np.errstate(invalid="ignore", divide="ignore"):
        return np.where(tp + fn > 0, 2 * tp / (2 * tp + fp + fn), np.nan)


def f1_difference(base: SegmentationScore, other: SegmentationScore, samples: int = 2000, level: float = 0.95, seed: int = 0) -> dict[str, tuple[float, float, float]]:
    """F1 of ``other`` minus F1 of ``base`` on the same images, per object and for the mean: (difference, low, high).

    The interval is a paired percentile bootstrap (``samples`` resamples at confidence
    ``level``): the same resampled images score both networks, so what two networks share
    (a hard image) cancels. Where every image's scene is known it resamples scenes, each
    with all its views: views of one static scene share its objects' arrangement, and
    counting them as independent would make the interval too narrow (12 scenes of 4 views
    are not 48 draws). Else it resamples images. The mean is over the objects that appear.
    """
    if len(base.per_image) != len(other.per_image) or not base.per_image:
        raise ValueError(f"both scores need the same images, got {len(base.per_image)} and {len(other.per_image)}")
    if base.groups != other.groups:
        raise ValueError("both scores need the same images, in the same scenes")
    a, b = np.stack(base.per_image), np.stack(other.per_image)  # (N, 3, C + 1)
    point = _f1_of_counts(b.sum(0)) - _f1_of_counts(a.sum(0))
    if base.scenes is not None:  # one row of summed counts per scene
        _, group = np.unique(np.array(base.groups), return_inverse=True)
        a, b = (np.stack([x[group == g].sum(0) for g in range(group.max() + 1)]) for x in (a, b))
    idx = np.random.default_rng(seed).integers(0, len(a), (samples, len(a)))
    fa, fb = _f1_of_counts(a[idx].sum(1)), _f1_of_counts(b[idx].sum(1))  # (S, C)
    d = fb - fa
    q = [(1 - level) / 2 * 100, (1 + level) / 2 * 100]
    out = {}
    for i, name in enumerate(base.classes):
        lo, hi = np.nanpercentile(d[:, i], q) if np.isfinite(d[:, i]).any() else (np.nan, np.nan)
        out[name] = (float(point[i]), float(lo), float(hi))
    with np.errstate(invalid="ignore"):
        mean = np.nanmean(d, axis=1)
    lo, hi = np.nanpercentile(mean, q)
    out["mean"] = (float(np.nanmean(point)), float(lo), float(hi))
    return out


@dataclass(frozen=True)
class GroundTruthObject:
    """What detection is scored against: class label, true centre (px) and visible share."""

    label: int
    center: tuple[float, float]
    visible_fraction: float


@dataclass
class DetectionScore:
    """Share of sufficiently visible objects found with a centre error under ``max_error_px``."""

    max_error_px: float = 10.0
    min_visible: float = 0.3
    pixel_scale: float = 1.0  # multiply errors by this to express them in another resolution's pixels
    found: int = 0
    total: int = 0
    errors: list[float] = field(default_factory=list)

    def add(self, detections: Sequence[Detection], truth: Sequence[GroundTruthObject]) -> None:
        for obj in truth:
            if obj.visible_fraction < self.min_visible:
                continue
            self.total += 1
            cands = [d for d in detections if d.label == obj.label]
            if not cands:
                continue
            err = min(np.hypot(d.center[0] - obj.center[0], d.center[1] - obj.center[1]) for d in cands) * self.pixel_scale
            self.errors.append(float(err))
            if err < self.max_error_px:
                self.found += 1

    @property
    def rate(self) -> float:
        return self.found / self.total if self.total else float("nan")


@dataclass
class RetrievalScore:
    """Share of RoIs whose best codebook entry is within ``max_error_deg`` of the truth (symmetry-aware)."""

    max_error_deg: float = 15.0
    errors_deg: list[float] = field(default_factory=list)

    def add(self, error_rad: float) -> None:
        self.errors_deg.append(float(np.degrees(error_rad)))

    @property
    def rate(self) -> float:
        e = np.asarray(self.errors_deg)
        return float((e < self.max_error_deg).mean()) if len(e) else float("nan")

    @property
    def median_deg(self) -> float:
        return float(np.median(self.errors_deg)) if self.errors_deg else float("nan")
