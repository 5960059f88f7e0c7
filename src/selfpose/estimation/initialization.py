"""The pose initialization loop (paper III-B): one RGB-D frame and the names on the table → a verified pose per object.

For every object the workspace named:

1. segmentation and centre voting find it (the detection of its class with the
   highest score);
2. PoseRBPF runs K steps on the frame around the detected centre, or, when
   segmentation found nothing, a global initialization over the image;
3. all estimates are rendered together (one object's pose explains another's
   occlusion) and each pose is refined with its SDF over Ω_obj;
4. rendered again, each pose is evaluated (render and compare);
5. objects that failed are initialized again with fresh particles (global
   initialization after the first retry, or at once without a detection) while
   their time budget lasts (45 s by default, as the paper allows); accepted
   poses stay fixed and keep explaining occlusion.

Returns per object its pose ``T_cam_obj``, the verdict (s, e, points, reason)
and the time spent per stage.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field, replace
from itertools import combinations

import numpy as np

from selfpose.estimation.evaluation import GateSettings, Verdict, depth_vouch, evaluate_pose, interior_points, intersection_share
from selfpose.estimation.rbpf import FilterSettings, PoseRBPF
from selfpose.estimation.refine import RefineSettings, refine_pose
from selfpose.estimation.sdf import cached_sdf
from selfpose.perception.depth_codebook import cached_depth_codebook
from selfpose.perception.detector import FrameSegmentation, ObjectDetector
from selfpose.perception.models import PerceptionModels

STAGES = ("segmentation", "filter", "refinement", "evaluation")


@dataclass(frozen=True)
class InitSettings:
    filter: FilterSettings = FilterSettings()
    refine: RefineSettings = RefineSettings()
    gate: GateSettings = GateSettings()
    refinement: bool = True  # SDF refinement after the filter
    time_budget_s: float = 45.0  # per object, as the paper allows
    max_attempts: int = 4  # initializations per object, at most
    min_class_pixels: int = 40  # fewer pixels of an object's class: treat it as not segmented


@dataclass
class ObjectPose:
    """The result for one object: pose (None if none was found), verdict, how it was found, time per stage (s)."""

    name: str
    T_cam_obj: np.ndarray | None
    verdict: Verdict
    attempts: int = 0
    method: str = ""  # "detection" or "global" (the last attempt's)
    times: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    filter_score: float = float("nan")
    T_filter: np.ndarray | None = None  # the last attempt's filter estimate, before refinement

    @property
    def accepted(self) -> bool:
        return self.verdict.accepted

    @property
    def total_time(self) -> float:
        return float(sum(self.times.values()))


class PoseInitializer:
    """Pose initialization with a fixed set of perception networks; call it on frames."""

    def __init__(self, perception: PerceptionModels, settings: InitSettings = InitSettings(), *, renderer=None, cache_dir=None):
        from selfpose.render.renderer import Renderer

        self.perception = perception
        self.settings = settings
        self.detector = ObjectDetector(perception.segmentation, perception.classes, perception.image_size)
        self._own_renderer = renderer is None
        self.renderer = renderer or Renderer()
        self.cache_dir = cache_dir
        self._sdfs: dict = {}
        self._depth_books: dict = {}
        self._interiors: dict = {}

    def close(self) -> None:
        if self._own_renderer:
            self.renderer.release()

    def __enter__(self) -> PoseInitializer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- assets ------------------------------------------------------------------------------------

    def sdf(self, name: str):
        if name not in self._sdfs:
            self._sdfs[name] = cached_sdf(self.perception.models[name], cache_dir=self.cache_dir)
        return self._sdfs[name]

    def depth_codebook(self, name: str):
        if name not in self._depth_books:
            p = self.perception
            self._depth_books[name] = cached_depth_codebook(p.models[name], p.roi_camera(name), p.codebooks[name].grid, cache_dir=self.cache_dir, renderer=self.renderer)
        return self._depth_books[name]

    def make_filter(self, name: str, seed: int, settings: FilterSettings | None = None) -> PoseRBPF:
        """A fresh PoseRBPF of ``name`` (``settings``: default the initializer's filter settings)."""
        p, s = self.perception, settings or self.settings.filter
        return PoseRBPF(
            p.autoencoders[name],
            p.codebooks[name],
            p.roi_camera(name),
            replace(s, seed=seed),
            depth_codebook=self.depth_codebook(name) if s.use_depth else None,
            diameter=p.models[name].diameter,
        )

    # -- the loop ----------------------------------------------------------------------------------

    def __call__(
        self,
        rgb: np.ndarray,
        depth: np.ndarray,
        K: np.ndarray,
        names: Sequence[str],
        progress: Callable[[str, str], None] | None = None,
        hints: Mapping[str, np.ndarray] | None = None,
        settings: InitSettings | None = None,
        fixed: Mapping[str, ObjectPose] | None = None,
    ) -> list[ObjectPose]:
        """Initialize the pose of every object in ``names`` on one frame (rgb (H, W, 3) uint8, depth (H, W) m, K (3, 3)).

        Raises ValueError (one line) for an object these networks do not know or a
        malformed frame; everything else ends as a failed verdict with its reason.
        ``progress(name, message)`` is called as objects are handled. ``hints`` maps
        names to (H, W) bool pixels known by other means to be the object's (the
        collection loop's single-object scenes: everything above the table); a hint
        stands in where the segmentation finds nothing of the object. ``settings``
        overrides the initializer's attempts and time budget for this call (a tracker's smaller budget).
        ``fixed`` maps other objects on the table to poses already verified in this frame (a
        tracker's objects while it initializes the lost ones): they are rendered with the
        estimates, so they explain occlusion, and a new pose that sits inside one of them fails.
        """
        rgb, depth, K, names = check_request(self.perception, rgb, depth, K, names)
        say = progress or (lambda name, msg: None)
        results = {n: ObjectPose(n, None, Verdict.failed("not estimated")) for n in names}
        if not names:
            return []
        for n, p in (fixed or {}).items():
            if n not in results and p.T_cam_obj is not None and p.accepted:
                results[n] = p
        if not (depth > 0).any():
            for r in results.values():
                r.verdict = Verdict.failed("the depth image has no valid pixel")
            return list(results.values())

        t0 = time.perf_counter()
        seg, masks = self.segment(rgb, depth, names, hints)
        t_seg = (time.perf_counter() - t0) / len(names)
        for r in results.values():
            r.times["segmentation"] = t_seg

        pending = list(names)
        while pending:
            for n in pending:
                r = results[n]
                t0 = time.perf_counter()
                r.attempts += 1
                det, mask = masks[n]
                global_search = det is None or r.attempts > 2
                say(n, f"attempt {r.attempts}: {'global initialization' if global_search else 'particles around the detection'}")
                r.method = "global" if global_search else "detection"
                try:
                    r.T_cam_obj, r.filter_score = self._run_filter(n, rgb, depth, K, det, mask, seg, global_search, seed=r.attempts, present=names)
                    r.T_filter = r.T_cam_obj
                except ValueError as e:  # no pixel to place particles on
                    r.T_cam_obj, r.verdict = None, Verdict.failed(str(e))
                r.times["filter"] += time.perf_counter() - t0
            self.verify(pending, results, rgb, depth, K, masks)
            budget, attempts = (settings or self.settings).time_budget_s, (settings or self.settings).max_attempts
            evaluated = pending
            pending = [n for n in pending if not results[n].accepted and results[n].attempts < attempts and results[n].total_time < budget and results[n].T_cam_obj is not None]
            for n in evaluated:
                r = results[n]
                say(n, "accepted" if r.accepted else f"failed: {r.verdict.reason}" + (" (retrying)" if n in pending else ""))
        return [results[n] for n in names]

    def verify(self, names: Sequence[str], results: dict[str, ObjectPose], rgb, depth, K, masks: dict) -> None:
        """SDF-refine (if enabled) and evaluate the poses of ``names`` in place, all posed objects rendered together.

        ``results`` maps every object on the table to its :class:`ObjectPose` (those not in
        ``names`` keep their pose and only explain occlusion); ``masks`` maps names to
        (detection or None, segmentation mask (H, W) bool or None), as :meth:`segment` gives.
        """
        if self.settings.refinement:
            self._refine(names, results, rgb, depth, K, masks)
        self._evaluate(names, results, rgb, depth, K, masks)

    def check_intersections(self, names: Sequence[str], results: dict[str, ObjectPose]) -> None:
        """Fail any accepted pose of ``names`` that interpenetrates another accepted pose in ``results`` (the others keep theirs)."""
        self._reject_intersections(names, results)

    def segment(self, rgb: np.ndarray, depth: np.ndarray, names: Sequence[str], hints: Mapping[str, np.ndarray] | None = None) -> tuple[FrameSegmentation, dict]:
        """Segmentation of a frame and, per name, (best detection or None, mask (H, W) bool or None).

        Where the segmentation finds nothing of an object, its hint (if any) is its mask.
        """
        seg = self.detector(rgb, depth)
        masks = {n: self._object_mask(seg, n) for n in names}
        for n, hint in (hints or {}).items():
            if n in masks and masks[n][1] is None and hint is not None and hint.sum() >= self.settings.min_class_pixels:
                masks[n] = (None, np.asarray(hint, dtype=bool))
        return seg, masks

    def _object_mask(self, seg: FrameSegmentation, name: str):
        """(best detection or None, mask (H, W) bool or None) of ``name``'s class."""
        label = self.perception.label(name)
        dets = [d for d in seg.detections if d.label == label]
        best = max(dets, key=lambda d: d.score) if dets else None
        if best is not None:
            return best, best.mask
        cls = seg.labels == label
        return None, (cls if cls.sum() >= self.settings.min_class_pixels else None)

    def _run_filter(self, name, rgb, depth, K, det, mask, seg, global_search: bool, seed: int, present: Sequence[str] = ()):
        f = self.make_filter(name, seed=self.settings.filter.seed * 1000 + seed)
        s = self.settings.filter
        if global_search:
            if mask is not None:
                candidates = mask
            else:  # nothing of its class: anywhere no other object on the table was detected
                # (a detection of a class not on the table is this object or another mistaken for it)
                on_table = {self.perception.label(n) for n in present if n != name}
                claimed = np.zeros(depth.shape, bool)
                for d in seg.detections:
                    if d.label in on_table:
                        claimed |= d.mask
                candidates = ~claimed
            f.init_global(depth, candidates)
            est = f.run(rgb, depth, K, mask, steps=s.global_steps)
        else:
            fallback = det.depth if np.isfinite(det.depth) and det.depth > 0 else float(np.median(depth[mask & (depth > 0)])) if (mask & (depth > 0)).any() else 0.5
            f.init_around(det.center, np.where(mask, depth, 0.0), fallback)
            est = f.run(rgb, depth, K, mask)
        return est.T_cam_obj, est.score

    def _render(self, results: dict[str, ObjectPose], K, shape):
        """Render every object that has a pose, together; returns (output, {name: instance id})."""
        placed = [(n, r) for n, r in results.items() if r.T_cam_obj is not None]
        ids = {n: i + 1 for i, (n, _) in enumerate(placed)}
        h, w = shape
        out = self.renderer.render(K, (w, h), [(self.perception.models[n], r.T_cam_obj) for n, r in placed])
        return out, ids

    def _for_each_rendered(self, stage: str, pending, results, depth, K, masks, fn) -> None:
        """Render every posed object together, then ``fn(name, result, predicted, visible, rendering)`` for each pending one.

        ``visible`` is the object's rendered visible pixels; ``predicted`` its segmentation,
        or, without one (global initialization of an object it missed), the rendered pixels
        with valid depth. Time goes to ``stage``, the render shared among the objects.
        """
        t0 = time.perf_counter()
        out, ids = self._render(results, K, depth.shape)
        share = (time.perf_counter() - t0) / max(len(pending), 1)
        for n in pending:
            r = results[n]
            if r.T_cam_obj is None:
                continue
            t1 = time.perf_counter()
            visible = out.mask == ids[n]
            _, mask = masks[n]
            fn(n, r, mask if mask is not None else visible & (depth > 0), visible, out)
            r.times[stage] += share + time.perf_counter() - t1

    def _refine(self, pending, results, rgb, depth, K, masks) -> None:
        s = self.settings.refine

        def refine(n, r, predicted, visible, out):
            r.T_cam_obj = refine_pose(self.sdf(n), depth, K, predicted, r.T_cam_obj, visible, out.depth, s).T_cam_obj

        for _ in range(s.rounds):
            self._for_each_rendered("refinement", pending, results, depth, K, masks, refine)

    def _evaluate(self, pending, results, rgb, depth, K, masks) -> None:
        p = self.perception

        g = self.settings.gate

        def evaluate(n, r, predicted, visible, out):
            r.verdict = evaluate_pose(rgb, depth, K, predicted, r.T_cam_obj, out.rgb, out.depth, visible, p.autoencoders[n], p.roi_camera(n), g)
            if g.depth_vouch and p.label(n) == p.UNSEGMENTED and masks[n][1] is not None:
                r.verdict = depth_vouch(r.verdict, visible, masks[n][1], g)

        self._for_each_rendered("evaluation", pending, results, depth, K, masks, evaluate)
        self._reject_intersections(pending, results)

    def _reject_intersections(self, pending, results) -> None:
        """Of two accepted poses that interpenetrate, the one with the lower similarity fails (see evaluation.py)."""
        g = self.settings.gate
        t0 = time.perf_counter()
        accepted = [n for n, r in results.items() if r.accepted]
        for a, b in combinations(accepted, 2):
            ra, rb = results[a], results[b]
            if not (ra.accepted and rb.accepted) or (a not in pending and b not in pending):
                continue  # one already failed here, or both were checked in an earlier round
            share = max(
                intersection_share(self._points(a), ra.T_cam_obj, self.sdf(b), rb.T_cam_obj, g.intersection_depth_m),
                intersection_share(self._points(b), rb.T_cam_obj, self.sdf(a), ra.T_cam_obj, g.intersection_depth_m),
            )
            if share > g.max_intersection:
                # a pose accepted in an earlier round stays; else the less similar one fails
                a_loses = b not in pending or (a in pending and ra.verdict.similarity < rb.verdict.similarity)
                loser, other = (ra, b) if a_loses else (rb, a)
                v = loser.verdict
                loser.verdict = Verdict(False, v.similarity, v.depth_error_m, v.points, f"intersects {other} ({share:.0%} of a volume inside the other)", v.agreement)
        for n in pending:
            results[n].times["evaluation"] += (time.perf_counter() - t0) / max(len(pending), 1)

    def _points(self, name: str) -> np.ndarray:
        if name not in self._interiors:
            self._interiors[name] = interior_points(self.sdf(name), 1000)
        return self._interiors[name]


def check_request(perception: PerceptionModels, rgb, depth, K, names: Sequence[str]) -> tuple[np.ndarray, np.ndarray, np.ndarray, list[str]]:
    """A pose request checked: the frame as arrays (ValueError for a malformed one) and ``names`` known to ``perception``, each once."""
    rgb, depth, K = _check_frame(rgb, depth, K)
    names = list(names)
    for n in names:
        perception.label(n)  # ValueError for an unknown object
    if len(set(names)) != len(names):
        raise ValueError(f"each object can be named once, got {names}")
    return rgb, depth, K, names


def _check_frame(rgb, depth, K):
    rgb = np.asarray(rgb)
    depth = np.asarray(depth, dtype=np.float32)
    K = np.asarray(K, dtype=np.float64)
    if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
        raise ValueError(f"rgb must be (H, W, 3) uint8, got {rgb.shape} {rgb.dtype}")
    if depth.shape != rgb.shape[:2]:
        raise ValueError(f"depth {depth.shape} and rgb {rgb.shape[:2]} differ in size")
    if K.shape != (3, 3) or not np.all(np.isfinite(K)) or K[0, 0] <= 0 or K[1, 1] <= 0:
        raise ValueError("K must be a (3, 3) pinhole matrix with positive focal lengths")
    depth = np.where(np.isfinite(depth) & (depth > 0), depth, 0.0).astype(np.float32)
    return rgb, depth, K
