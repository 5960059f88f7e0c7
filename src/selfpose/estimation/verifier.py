"""The pose check every estimator shares: SDF refinement and the render-and-compare gate, all posed objects rendered together.

Initialization, tracking (the filter's and the carried poses), PoseCNN's
baseline and the grasping trials' re-checks of known poses all verify through
one :class:`PoseVerifier`: the objects with a pose are rendered together (one
explains another's occlusion), each pending pose is refined against the depth
with its SDF (:mod:`selfpose.estimation.refine`), rendered again and judged by
the gate (:mod:`selfpose.estimation.evaluation`), and of two accepted poses
that interpenetrate the less similar one fails. Where the caller knows the
table (``support``: its plane in the camera's frame), a pose that sinks into it
fails too (:func:`selfpose.estimation.evaluation.support_depth`).
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from itertools import combinations

import numpy as np

from selfpose.estimation.evaluation import GateSettings, Verdict, depth_vouch, evaluate_pose, interior_points, intersection_share, support_depth
from selfpose.estimation.pose import ObjectPose
from selfpose.estimation.refine import RefineSettings, refine_pose
from selfpose.estimation.sdf import cached_sdf
from selfpose.perception.models import PerceptionModels


class PoseVerifier:
    """Refinement and the gate over one set of perception networks (the auto-encoders judge colour) and the system's renderer."""

    def __init__(self, perception: PerceptionModels, renderer, refine: RefineSettings = RefineSettings(), gate: GateSettings = GateSettings(),
                 *, refinement: bool = True, cache_dir=None):
        self.perception = perception
        self.renderer = renderer
        self.refine_settings = refine
        self.gate = gate
        self.refinement = refinement
        self.cache_dir = cache_dir
        self._sdfs: dict = {}
        self._interiors: dict = {}

    def sdf(self, name: str):
        """The object's :class:`~selfpose.estimation.sdf.SignedDistanceField` (built once, cached)."""
        if name not in self._sdfs:
            self._sdfs[name] = cached_sdf(self.perception.models[name], cache_dir=self.cache_dir)
        return self._sdfs[name]

    def verify(self, names: Sequence[str], results: dict[str, ObjectPose], rgb, depth, K, masks: dict, support: np.ndarray | None = None,
               rounds: int | None = None, refine: RefineSettings | None = None) -> None:
        """SDF-refine (if enabled) and evaluate the poses of ``names`` in place, all posed objects rendered together.

        ``results`` maps every object on the table to its :class:`ObjectPose` (those not in
        ``names`` keep their pose and only explain occlusion); ``masks`` maps names to
        (detection or None, segmentation mask (H, W) bool or None), as ``PoseInitializer.segment`` gives.
        ``support``: the table's plane (n, d) (4,) in the camera's frame, where known
        (:func:`~selfpose.estimation.evaluation.table_plane`); a pose sinking into it fails.
        ``rounds``: refinement rounds (default the settings'; a pose refined on the last frame needs fewer).
        ``refine``: refinement settings for this call (default the verifier's).
        """
        if self.refinement:
            self._refine(names, results, rgb, depth, K, masks, rounds, refine)
        self._evaluate(names, results, rgb, depth, K, masks, support)

    def check_intersections(self, names: Sequence[str], results: dict[str, ObjectPose]) -> None:
        """Fail any accepted pose of ``names`` that interpenetrates another accepted pose in ``results`` (the others keep theirs)."""
        self._reject_intersections(names, results)

    def _render(self, results: dict[str, ObjectPose], K, shape, colour: bool = True):
        """Render every object that has a pose, together (depth and mask alone without ``colour``); returns (output, {name: instance id})."""
        placed = [(n, r) for n, r in results.items() if r.T_cam_obj is not None]
        ids = {n: i + 1 for i, (n, _) in enumerate(placed)}
        h, w = shape
        out = self.renderer.render(K, (w, h), [(self.perception.models[n], r.T_cam_obj) for n, r in placed], colour=colour)
        return out, ids

    def _for_each_rendered(self, stage: str, pending, results, depth, K, masks, fn, colour: bool = True) -> None:
        """Render every posed object together, then ``fn(name, result, predicted, visible, rendering)`` for each pending one.

        ``visible`` is the object's rendered visible pixels; ``predicted`` its segmentation,
        or, without one (global initialization of an object it missed), the rendered pixels
        with valid depth. Time goes to ``stage``, the render shared among the objects.
        ``colour``: False renders depth and mask alone (the rendering's rgb is None).
        """
        t0 = time.perf_counter()
        out, ids = self._render(results, K, depth.shape, colour)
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

    def _refine(self, pending, results, rgb, depth, K, masks, rounds: int | None = None, settings: RefineSettings | None = None) -> None:
        s = self.refine_settings if settings is None else settings

        def refine(n, r, predicted, visible, out):
            r.T_cam_obj = refine_pose(self.sdf(n), depth, K, predicted, r.T_cam_obj, visible, out.depth, s).T_cam_obj

        for _ in range(s.rounds if rounds is None else rounds):  # refinement needs the rendered depth and mask alone
            self._for_each_rendered("refinement", pending, results, depth, K, masks, refine, colour=False)

    def _evaluate(self, pending, results, rgb, depth, K, masks, support=None) -> None:
        p = self.perception

        g = self.gate

        def evaluate(n, r, predicted, visible, out):
            r.verdict = evaluate_pose(rgb, depth, K, predicted, r.T_cam_obj, out.rgb, out.depth, visible, p.autoencoders[n], p.roi_camera(n), g)
            if g.depth_vouch and p.label(n) == p.UNSEGMENTED and masks[n][1] is not None:
                r.verdict = depth_vouch(r.verdict, visible, masks[n][1], g)
            sink = support_depth(self._points(n), r.T_cam_obj, support) if support is not None else 0.0
            if sink > g.support_tolerance_m:
                v = r.verdict
                r.verdict = Verdict(False, v.similarity, v.depth_error_m, v.points, f"sinks {sink * 1000:.0f} mm into the table", v.agreement)

        self._for_each_rendered("evaluation", pending, results, depth, K, masks, evaluate)
        self._reject_intersections(pending, results)

    def _reject_intersections(self, pending, results) -> None:
        """Of two accepted poses that interpenetrate, the one with the lower similarity fails (see evaluation.py)."""
        g = self.gate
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
