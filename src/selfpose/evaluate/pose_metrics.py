"""ADD, ADD-S and their accuracy–threshold curves (PoseCNN's AUC, which the paper reports).

Definitions, identical to the BOP toolkit's ``add`` and ``adi`` (pose_error.py):

- ADD  = mean over model points x of ‖(R x + t) − (R̂ x + t̂)‖
- ADD-S = mean over model points x of min over model points y of ‖(R x + t) − (R̂ y + t̂)‖

(the ground-truth-posed point's nearest estimated-posed point). The functions
themselves live in :mod:`selfpose.evaluate.pose_error`; this module scores
sets of them. The accuracy–threshold curve is the share of estimates with an
error below each threshold from 0 to 10 cm; its area, normalised to 1 (PoseCNN's
convention: 1 means every error is 0), is the AUC. A failed estimate counts as
an infinite error, so it lowers the AUC instead of being skipped.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

MAX_THRESHOLD_M = 0.10
"""Upper end of the accuracy–threshold curve (PoseCNN, the paper): 10 cm."""


def accuracy_curve(errors_m: Sequence[float], max_threshold: float = MAX_THRESHOLD_M, steps: int = 1000) -> tuple[np.ndarray, np.ndarray]:
    """(thresholds (steps,), accuracy (steps,)): share of ``errors_m`` (metres; inf or NaN = failed) ≤ each threshold.

    Thresholds run from 0 to ``max_threshold`` inclusive, evenly spaced.
    """
    e = np.asarray(errors_m, dtype=np.float64).ravel()
    e = np.where(np.isfinite(e), e, np.inf)
    thresholds = np.linspace(0.0, max_threshold, steps)
    if e.size == 0:
        return thresholds, np.zeros(steps)
    acc = np.searchsorted(np.sort(e), thresholds, side="right") / e.size
    return thresholds, acc


def auc(errors_m: Sequence[float], max_threshold: float = MAX_THRESHOLD_M) -> float:
    """Area under the accuracy–threshold curve up to ``max_threshold``, normalised to [0, 1].

    Computed exactly: with accuracy a(τ) = share of errors ≤ τ, the area is
    mean over estimates of (1 − min(e, τ_max) / τ_max), infinite errors adding 0.
    NaN for an empty set.
    """
    e = np.asarray(errors_m, dtype=np.float64).ravel()
    if e.size == 0:
        return float("nan")
    e = np.where(np.isfinite(e), e, np.inf)
    return float(np.mean(1.0 - np.minimum(e, max_threshold) / max_threshold))


def share_below(errors_m: Sequence[float], threshold_m: float) -> float:
    """Share of errors strictly below ``threshold_m`` (failed estimates count as above); NaN for none."""
    e = np.asarray(errors_m, dtype=np.float64).ravel()
    if e.size == 0:
        return float("nan")
    return float(np.mean(np.where(np.isfinite(e), e, np.inf) < threshold_m))
