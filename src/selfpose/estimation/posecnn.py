"""PoseCNN as a baseline (paper IV-B): the same segmentation and centre voting, then each pose regressed directly.

For every object the workspace named:

1. segmentation and centre voting find it (the detection of its class with the
   highest score, as the particle filter's loop takes it);
2. its translation is the Hough centre (u, v) at the predicted centre depth z,
   t = z · K⁻¹ (u, v, 1); its rotation the rotation head's estimate
   (:mod:`selfpose.perception.rotation_head`) from the detection's masked RoI
   of the full-resolution frame at (u, v, z), or, for a head on the decoder's
   maps, from its box; turned from the RoI to the camera by the ray through (u, v);
3. optionally (``refinement``), the SDF refinement the particle filter's poses
   get, all estimates rendered together (the analogue of PoseCNN + ICP);
4. the gate evaluates each pose, so the results carry the same verdicts.

There is no re-initialization: PoseCNN makes one estimate per detection, and
an object that was not detected has no pose. The results are the particle
filter's :class:`~selfpose.estimation.initialization.ObjectPose`, so poses.json
and the overlay are written by the same code; their stages are
:data:`STAGES` and ``T_filter`` is the regressed pose before refinement.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np

from selfpose.estimation.evaluation import GateSettings, Verdict
from selfpose.estimation.initialization import InitSettings, ObjectPose, PoseInitializer, check_request
from selfpose.estimation.refine import RefineSettings
from selfpose.perception.hough import Detection
from selfpose.perception.models import PerceptionModels
from selfpose.perception.roi import pose_from_roi
from selfpose.perception.rotation_head import RotationHead, detection_box, predict_roi_rotations, predict_rotations

STAGES = ("segmentation", "regression", "refinement", "evaluation")
METHOD = "posecnn"


@dataclass(frozen=True)
class PoseCNNSettings:
    refinement: bool = False  # SDF refinement of the regressed poses (PoseCNN + ICP's place)
    refine: RefineSettings = RefineSettings()
    gate: GateSettings = GateSettings()
    min_class_pixels: int = 40  # as the particle filter's loop: fewer pixels of a class, not segmented


def detection_pose(K: np.ndarray, detection: Detection, depth_m: float, R_roi_obj: np.ndarray) -> np.ndarray:
    """``T_cam_obj`` (4, 4) metres of an object detected at ``detection.center`` (pixels) at centre depth ``depth_m``, seen in its RoI with ``R_roi_obj`` (3, 3)."""
    u, v = detection.center
    return pose_from_roi(K, u, v, depth_m, R_roi_obj)


class PoseCNNEstimator:
    """PoseCNN's estimates with fixed networks (the particle filter's segmentation and gate, a rotation head); call it on frames."""

    def __init__(self, perception: PerceptionModels, head: RotationHead, settings: PoseCNNSettings = PoseCNNSettings(), *, renderer=None, cache_dir=None):
        self.perception = perception
        self.head = head
        self.settings = settings
        # The particle filter's loop lends its segmentation, refinement and gate, so that only the estimate differs.
        loop = InitSettings(refine=settings.refine, gate=settings.gate, refinement=settings.refinement, max_attempts=1, min_class_pixels=settings.min_class_pixels)
        self.loop = PoseInitializer(perception, loop, renderer=renderer, cache_dir=cache_dir)

    def close(self) -> None:
        self.loop.close()

    def __enter__(self) -> PoseCNNEstimator:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    def __call__(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, names: Sequence[str], progress: Callable[[str, str], None] | None = None) -> list[ObjectPose]:
        """The pose of every object in ``names`` on one frame (rgb (H, W, 3) uint8, depth (H, W) m, K (3, 3)).

        Raises ValueError (one line) for an object these networks do not know or a
        malformed frame; an object without a detection ends as a failed verdict.
        """
        rgb, depth, K, names = check_request(self.perception, rgb, depth, K, names)
        say = progress or (lambda name, msg: None)
        results = {n: ObjectPose(n, None, Verdict.failed("not detected"), method=METHOD, times=dict.fromkeys(STAGES, 0.0)) for n in names}
        if not names:
            return []

        t0 = time.perf_counter()
        _, masks = self.loop.segment(rgb, depth, names)
        for r in results.values():
            r.times["segmentation"] = (time.perf_counter() - t0) / len(names)

        t0 = time.perf_counter()
        depths = {n: _centre_depth(masks[n][0], depth) for n in names if masks[n][0] is not None}
        for n, z in depths.items():
            if z is None:
                results[n].attempts = 1
                results[n].verdict = Verdict.failed("no centre depth: neither predicted nor measured")
        found = [n for n, z in depths.items() if z is not None]
        dets = [masks[n][0] for n in found]
        labels = np.array([d.label for d in dets], dtype=np.int64)
        if self.head.cfg.features == "roi":
            uvz = np.array([[*d.center, depths[n]] for n, d in zip(found, dets)]).reshape(-1, 3)
            models = [self.perception.models[c] for c in self.perception.classes]
            R_roi = predict_roi_rotations(self.head, models, rgb, K, [masks[n][1] for n in found], uvz, labels)
        else:
            R_roi = predict_rotations(self.head, self.perception.segmentation, rgb, depth, np.array([detection_box(d.box) for d in dets]).reshape(-1, 4),
                                      labels, self.perception.image_size)
        posed = []
        for n, det, R in zip(found, dets, R_roi):
            r = results[n]
            r.attempts = 1
            r.T_cam_obj = r.T_filter = detection_pose(K, det, depths[n], R)
            r.filter_score = float(det.score)
            posed.append(n)
        for n in names:
            results[n].times["regression"] = (time.perf_counter() - t0) / len(names)
            say(n, "regressed from its detection" if n in posed else results[n].verdict.reason)

        if posed:
            self.loop.verifier.verify(posed, results, rgb, depth, K, masks)
        for n in posed:
            r = results[n]
            say(n, "accepted" if r.accepted else f"failed: {r.verdict.reason}")
        return [results[n] for n in names]


def _centre_depth(det: Detection, depth: np.ndarray) -> float | None:
    """The detection's predicted centre depth (m), else the median measured depth over its mask, else None."""
    return det.depth if np.isfinite(det.depth) and det.depth > 0 else _observed_depth(depth, det.mask)


def _observed_depth(depth: np.ndarray, mask: np.ndarray) -> float | None:
    """Median measured depth (m) over ``mask`` (H, W) bool, None without a valid pixel."""
    d = depth[mask & (depth > 0)]
    return float(np.median(d)) if len(d) else None
