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
   poses stay fixed and keep explaining occlusion. A pose that failed only on
   colour while depth confirms its shape (:attr:`Verdict.shape`) is tried again
   with the RGB-D filter (the depth codebook weighs the particles' rotations),
   and its object stops after ``shape_attempts``: a look that differs from the
   model (a product update) fails colour at every pose, and scene fusion judges
   such shape-only candidates across views. A pose the gate passed whose shape
   check failed (colour passed a wrong pose: depth over the rendered object
   disagrees) is tried again too. Each object keeps its best attempt (by the
   verdict's rank, :attr:`Verdict.rank`, then the smaller depth error).

Returns per object its pose ``T_cam_obj``, the verdict (s, e, points, reason)
and the time spent per stage.
"""

from __future__ import annotations

import hashlib
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, replace

import numpy as np

from selfpose.estimation.depth_objects import above_plane, fit_plane, unexplained_masks
from selfpose.estimation.evaluation import GateSettings, Verdict
from selfpose.estimation.pose import STAGES, ObjectPose

__all__ = ["STAGES", "FilterRuns", "InitSettings", "ObjectPose", "PoseInitializer", "above_plane", "check_request"]
from selfpose.estimation.rbpf import FilterSettings, PoseRBPF, with_depth
from selfpose.estimation.refine import RefineSettings
from selfpose.estimation.verifier import PoseVerifier
from selfpose.perception.depth_codebook import cached_depth_codebook
from selfpose.perception.detector import FrameSegmentation, ObjectDetector
from selfpose.perception.models import PerceptionModels


@dataclass(frozen=True)
class InitSettings:
    filter: FilterSettings = FilterSettings()
    refine: RefineSettings = RefineSettings()
    gate: GateSettings = GateSettings()
    refinement: bool = True  # SDF refinement after the filter
    time_budget_s: float = 45.0  # per object, as the paper allows
    max_attempts: int = 4  # initializations per object, at most
    min_class_pixels: int = 40  # fewer pixels of an object's class: treat it as not segmented
    depth_when_colour_fails: bool = True  # after an attempt that failed on colour alone, the next ones run the RGB-D filter
    shape_attempts: int = 2  # attempts, at most, for an object whose best pose so far passed the shape check only
    depth_objects: bool = True  # an object with no segmentation class: its pixels from depth (what stands on the table, unexplained)
    blob_candidates: int = 3  # such an object's attempts go through this many blobs (its own, then the others by size)
    min_alternative_share: float = 0.25  # ... the others only where at least this share of its smallest silhouette there (no slivers)
    depth_for_depth_objects: bool = True  # such an object (its look unknown to colour) runs the RGB-D filter from its first attempt


class FilterRuns:
    """The filter runs of one set of networks, by their inputs: a run asked for again is answered from here.

    A run of PoseRBPF is a function of its inputs: the frame, the object, its mask
    and detection (or global search's candidate pixels), the filter's settings and
    its seed. Experiments that initialize the same held-out images again (the pose
    figure's particle axis, whose global initializations never depend on it; the RGB
    filter's attempts that switch to RGB-D; the gallery's images) are handed these
    runs instead of repeating them, and get the same poses. Each run keeps the
    seconds it took, which the answered attempt reports as its time.
    Hand one to :class:`PoseInitializer` (``runs=``) built on the same ``perception``.
    """

    def __init__(self, perception: PerceptionModels):
        self.perception = perception
        self._runs: dict[tuple, tuple[np.ndarray, float, float]] = {}
        self.answered = 0  # runs answered from here (not run again)

    def __len__(self) -> int:
        return len(self._runs)

    def run(self, key: tuple, work: Callable[[], tuple[np.ndarray, float]]) -> tuple[np.ndarray, float, float]:
        """(T_cam_obj, score, seconds) of the run ``key`` names, done by ``work`` the first time."""
        if key in self._runs:
            self.answered += 1
        else:
            t0 = time.perf_counter()
            T, score = work()
            self._runs[key] = (T, score, time.perf_counter() - t0)
        T, score, seconds = self._runs[key]
        return T.copy(), score, seconds


def _digest(*arrays) -> str:
    """A digest of arrays' shapes, types and bytes (None stands for itself)."""
    h = hashlib.blake2b(digest_size=16)
    for a in arrays:
        if a is None:
            h.update(b"none")
        else:
            a = np.ascontiguousarray(a)
            h.update(f"{a.shape}{a.dtype}".encode())
            h.update(a.tobytes())
    return h.hexdigest()


class PoseInitializer:
    """Pose initialization with a fixed set of perception networks; call it on frames.

    ``runs``: a :class:`FilterRuns` of the same networks that answers filter runs
    already done (experiments on the same images); None: every run is done here.
    """

    def __init__(self, perception: PerceptionModels, settings: InitSettings = InitSettings(), *, renderer=None, cache_dir=None,
                 runs: FilterRuns | None = None):
        from selfpose.render.renderer import Renderer

        if runs is not None and runs.perception is not perception:
            raise ValueError("the filter runs handed in belong to another set of networks")
        self.runs = runs
        self.perception = perception
        self.detector = ObjectDetector(perception.segmentation, perception.classes, perception.image_size)
        self._own_renderer = renderer is None
        self.renderer = renderer or Renderer()
        self.cache_dir = cache_dir
        self.verifier = PoseVerifier(perception, self.renderer, settings.refine, settings.gate, refinement=settings.refinement, cache_dir=cache_dir)
        self.settings = settings  # the verifier follows them (see the setter)
        self._depth_books: dict = {}

    @property
    def settings(self) -> InitSettings:
        return self._settings

    @settings.setter
    def settings(self, settings: InitSettings) -> None:
        """New settings; the verifier takes their refinement and gate."""
        self._settings = settings
        if hasattr(self, "verifier"):
            self.verifier.refine_settings, self.verifier.gate, self.verifier.refinement = settings.refine, settings.gate, settings.refinement

    def close(self) -> None:
        if self._own_renderer:
            self.renderer.release()

    def __enter__(self) -> PoseInitializer:
        return self

    def __exit__(self, *exc) -> None:
        self.close()

    # -- assets ------------------------------------------------------------------------------------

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
        support: np.ndarray | None = None,
        also_present: Sequence[str] = (),
        budgets: Mapping[str, float] | None = None,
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
        ``support``: the table's plane in the camera's frame, where the caller knows it
        (:func:`~selfpose.estimation.evaluation.table_plane`); a pose sinking into it fails.
        ``also_present``: other objects on the table, not estimated here; what the segmentation
        finds of them explains pixels, so that no object without a class is looked for there.
        ``budgets``: seconds per object for this call where they differ from the settings' time
        budget (a grasp's neighbours, whose poses only keep the arm off them, get less than its target).
        """
        rgb, depth, K, names = check_request(self.perception, rgb, depth, K, names)
        say = progress or (lambda name, msg: None)
        results = {n: ObjectPose(n, None, Verdict.failed("not estimated")) for n in names}
        if not names:
            return []
        models = self.perception
        from_depth = [n for n in names if models.label(n) == models.UNSEGMENTED and not (hints and hints.get(n) is not None)]
        if from_depth and len(from_depth) < len(names) and self.settings.depth_objects:
            # the segmented objects first; their verified poses then explain their pixels, so that what the segmentation
            # mistook for one of them (a banana called the mustard bottle) is left to the objects found from depth
            first = self(rgb, depth, K, [n for n in names if n not in from_depth], progress, hints, settings, fixed, support, [*also_present, *from_depth], budgets)
            known = {**(fixed or {}), **{r.name: r for r in first if r.accepted}}
            rest = [r.name for r in first if not r.accepted]
            second = self(rgb, depth, K, from_depth, progress, hints, settings, known, support, [*also_present, *rest], budgets)
            out = {r.name: r for r in [*first, *second]}
            return [out[n] for n in names]
        for n, p in (fixed or {}).items():
            if n not in results and p.T_cam_obj is not None and p.accepted:
                results[n] = p
        if not (depth > 0).any():
            for r in results.values():
                r.verdict = Verdict.failed("the depth image has no valid pixel")
            return list(results.values())

        t0 = time.perf_counter()
        others = list(dict.fromkeys(n for n in [*(fixed or {}), *also_present] if n not in names))  # their pixels are explained
        known = {n: r.T_cam_obj for n, r in (fixed or {}).items() if r.T_cam_obj is not None and r.accepted}
        seg, masks, blobs = self._segment(rgb, depth, [*names, *others], hints, K, support, known)
        t_seg = (time.perf_counter() - t0) / len(names)
        for r in results.values():
            r.times["segmentation"] = t_seg

        above = above_plane(depth, K, support) if support is not None else None
        pending = list(names)
        best: dict[str, tuple] = {}  # per object its best attempt so far: (T_cam_obj, verdict, T_filter, filter_score, method)
        colour_failed: set[str] = set()
        cfg = settings or self.settings
        budget = {n: (budgets or {}).get(n, cfg.time_budget_s) for n in names}
        while pending:
            for n in pending:
                r = results[n]
                t0 = time.perf_counter()
                r.attempts += 1
                if len(blobs.get(n, ())) > 1:  # found from depth: each attempt the next blob that could be it
                    masks[n] = (None, blobs[n][(r.attempts - 1) % len(blobs[n])])
                det, mask = masks[n]
                global_search = det is None or r.attempts > 2
                use_depth = (n in colour_failed and self.settings.depth_when_colour_fails) or (n in blobs and self.settings.depth_for_depth_objects)
                say(n, f"attempt {r.attempts}: {'global initialization' if global_search else 'particles around the detection'}" + (" (RGB-D)" * use_depth))
                r.method = "global" if global_search else "detection"
                try:
                    r.T_cam_obj, r.filter_score, seconds = self._run_filter(n, rgb, depth, K, det, mask, seg, global_search, seed=r.attempts,
                                                                            present=[*names, *others], use_depth=use_depth, above=above)
                    r.T_filter = r.T_cam_obj
                    r.times["filter"] += seconds
                except ValueError as e:  # no pixel to place particles on
                    r.T_cam_obj, r.verdict = None, Verdict.failed(str(e))
                    r.times["filter"] += time.perf_counter() - t0
            self.verifier.verify(pending, results, rgb, depth, K, masks, support)
            for n in pending:
                r = results[n]
                if (r.verdict.shape and not r.accepted) or r.verdict.reason.startswith("similarity"):
                    colour_failed.add(n)
                if n not in best or _better_attempt(r.verdict, best[n][1]):
                    best[n] = (r.T_cam_obj, r.verdict, r.T_filter, r.filter_score, r.method)
            evaluated = pending
            # done when the gate and the shape check both passed; a shape-only best stops after shape_attempts
            pending = [n for n in pending if results[n].verdict.rank < 3 and results[n].attempts < (cfg.shape_attempts if best[n][1].shape else cfg.max_attempts)
                       and results[n].total_time < budget[n] and results[n].T_cam_obj is not None]
            for n in evaluated:
                r = results[n]
                say(n, "accepted" if r.accepted else f"failed: {r.verdict.reason}" + (" (shape passed)" * r.verdict.shape) + (" (retrying)" if n in pending else ""))
        for n, (T, verdict, T_filter, score, method) in best.items():
            r = results[n]
            if verdict is not r.verdict:  # an earlier attempt was better than the last
                r.T_cam_obj, r.verdict, r.T_filter, r.filter_score, r.method = T, verdict, T_filter, score, method
        return [results[n] for n in names]

    def segment(self, rgb: np.ndarray, depth: np.ndarray, names: Sequence[str], hints: Mapping[str, np.ndarray] | None = None,
                K: np.ndarray | None = None, support: np.ndarray | None = None, known: Mapping[str, np.ndarray] | None = None) -> tuple[FrameSegmentation, dict]:
        """Segmentation of a frame and, per name, (best detection or None, mask (H, W) bool or None).

        Where the segmentation finds nothing of an object, its hint (if any) is its mask.
        An object the segmentation has no class for and no hint covers gets, where ``K``
        is given, a blob of what stands on the table that no other object on it
        explains (:mod:`selfpose.estimation.depth_objects`; the table is the plane fitted
        to the frame's depth, near ``support`` where given). ``known``: poses (name →
        ``T_cam_obj``) taken as right in this frame (verified, or carried by a tracker):
        their rendered silhouettes explain their objects' pixels, not the segmentation's
        masks of them, which may hold the new object too where it looks like one of them.
        With ``K``, their projected origins also seed the voting of their classes
        (:class:`~selfpose.perception.detector.ObjectDetector`): where a class's pixels point
        at its pose's origin, that is its detection's centre, found without the accumulator.
        """
        return self._segment(rgb, depth, names, hints, K, support, known)[:2]

    def _segment(self, rgb, depth, names, hints, K, support, known) -> tuple[FrameSegmentation, dict, dict[str, list[np.ndarray]]]:
        """:meth:`segment`, and per object found from depth its candidate blobs (its own first, then the others by size)."""
        seg = self.detector(rgb, depth, seeds=self._seeds(known, K))
        masks = {n: self._object_mask(seg, n) for n in names}
        for n, hint in (hints or {}).items():
            if n in masks and masks[n][1] is None and hint is not None and hint.sum() >= self.settings.min_class_pixels:
                masks[n] = (None, np.asarray(hint, dtype=bool))
        p = self.perception
        lacking = [n for n in names if masks[n][1] is None and p.label(n) == p.UNSEGMENTED]
        blobs: dict[str, list[np.ndarray]] = {}
        if lacking and K is not None and self.settings.depth_objects:
            plane = fit_plane(depth, K, near=support)  # the table as this frame measures it (forward kinematics' is tilted by its hand-eye error)
            plane = support if plane is None else plane
            if plane is not None:
                posed = {n: T for n, T in (known or {}).items() if n not in lacking and n in p.models}
                present = [p.label(n) for n in names if p.label(n) != p.UNSEGMENTED and n not in posed]
                explained = np.isin(seg.labels, present)
                if posed:
                    h, w = depth.shape
                    explained |= self.renderer.render(K, (w, h), [(p.models[n], T) for n, T in posed.items()], colour=False).mask > 0
                blobs = unexplained_masks(lacking, above_plane(depth, K, plane), explained, {n: p.models[n].diameter for n in lacking},
                                          min_pixels=self.settings.min_class_pixels, alternatives=self.settings.blob_candidates,
                                          min_alternative_share=self.settings.min_alternative_share, depth=depth, focal_px=float(K[0, 0]),
                                          smallest_face_m2={n: float(np.prod(np.sort(p.models[n].extents)[:2])) for n in lacking})
                for n, candidates in blobs.items():
                    masks[n] = (None, candidates[0])
        return seg, masks, blobs

    def _seeds(self, known: Mapping[str, np.ndarray] | None, K: np.ndarray | None) -> dict[int, tuple[float, float]] | None:
        """Per segmentation label, the projected origin (u, v) of its object's known pose (in front of the camera)."""
        if not known or K is None:
            return None
        p, seeds = self.perception, {}
        for n, T in known.items():
            if n in p.models and p.label(n) != p.UNSEGMENTED and T[2, 3] > 1e-6:
                u, v, z = K @ T[:3, 3]
                seeds[p.label(n)] = (float(u / z), float(v / z))
        return seeds or None

    def _object_mask(self, seg: FrameSegmentation, name: str):
        """(best detection or None, mask (H, W) bool or None) of ``name``'s class."""
        label = self.perception.label(name)
        dets = [d for d in seg.detections if d.label == label]
        best = max(dets, key=lambda d: d.score) if dets else None
        if best is not None:
            return best, best.mask
        cls = seg.labels == label
        return None, (cls if cls.sum() >= self.settings.min_class_pixels else None)

    def _run_filter(self, name, rgb, depth, K, det, mask, seg, global_search: bool, seed: int, present: Sequence[str] = (), use_depth: bool = False,
                    above: np.ndarray | None = None) -> tuple[np.ndarray, float, float]:
        """(T_cam_obj, the filter's score, seconds) of one attempt's filter run (answered by :attr:`runs` where it holds the same run)."""
        t0 = time.perf_counter()
        s = replace(with_depth(self.settings.filter) if use_depth else self.settings.filter, seed=self.settings.filter.seed * 1000 + seed)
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
                if above is not None and (candidates & above).any():  # and, where the table is known, above it
                    candidates = candidates & above

            def work():
                f = self.make_filter(name, seed=s.seed, settings=s)
                f.init_global(depth, candidates)
                est = f.run(rgb, depth, K, mask, steps=s.global_steps)
                return est.T_cam_obj, est.score

            key = (name, replace(s, particles=0), "global", _digest(rgb, depth, K, mask, candidates))  # global search never uses ``particles``
        else:
            fallback = det.depth if np.isfinite(det.depth) and det.depth > 0 else float(np.median(depth[mask & (depth > 0)])) if (mask & (depth > 0)).any() else 0.5

            def work():
                f = self.make_filter(name, seed=s.seed, settings=s)
                f.init_around(det.center, np.where(mask, depth, 0.0), fallback)
                est = f.run(rgb, depth, K, mask)
                return est.T_cam_obj, est.score

            key = (name, s, "around", tuple(map(float, det.center)), float(fallback), _digest(rgb, depth, K, mask))
        if self.runs is None:
            T, score = work()
            return T, score, time.perf_counter() - t0
        return self.runs.run(key, work)

def _better_attempt(new: Verdict, old: Verdict) -> bool:
    """Whether an attempt's verdict beats an earlier one's: passed over shape-only over failed; at the same rank the smaller depth error.

    Between two failed attempts the later one stands (its reason is the one to report).
    """
    if new.rank != old.rank:
        return new.rank > old.rank
    return new.rank == 0 or new.depth_error_m < old.depth_error_m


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
