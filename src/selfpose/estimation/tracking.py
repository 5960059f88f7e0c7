"""Pose tracking while the camera moves (paper III-C): every object's PoseRBPF follows it from frame to frame.

A track starts from a pose initialization. For each new frame, with the camera
pose ``T_base_cam`` from forward kinematics:

1. motion: the camera moved by ``T_cam1_cam0 = T_base_cam1⁻¹ · T_base_cam0``;
   each object's particles move with it, t' = ΔR t + Δt + N(0, Σt), and their
   rotation distributions are shifted by ΔR on the grid and blurred by ΣR
   (:meth:`PoseRBPF.move`);
2. one filter step on the frame (segmentation of the frame masks the RoIs);
3. verification: all estimates rendered together, each SDF-refined and
   evaluated by the gate (:meth:`PoseInitializer.verify`). An accepted
   refinement pulls the particles by its correction, so the filter does not
   drift away from what the depth confirms;
4. the carried pose competes: the scene is static while the camera sweeps, so
   an object's last verified pose, kept in the base frame and brought into the
   new camera by forward kinematics, is a second candidate. All carried poses
   are rendered together, refined and gated as the filter's were, and per
   object the better one wins (:func:`better_candidate`): by the verdict's rank
   (the gate and the shape check passed, then the shape check alone, then the
   gate alone, then neither: depth over the whole rendered object outranks
   colour); between two of the same rank the carried one stays unless the
   filter's depth error is lower by ``switch_margin_m``. The carried pose is the
   last that passed both; an object that has none carries its last shape-only
   pose instead, and its filter weighs depth (RGB-D). When the
   carried pose wins, the particles start again around it, so one filter step
   that jumps to another mode (a look-alike view, a weak network) cannot throw
   away a pose the depth confirmed;
5. an object whose evaluation failed ``lost_after`` frames in a row is
   initialized again from the current frame, the tracked objects rendered
   beside it and a pose inside one of them rejected (tracking recovers from
   loss instead of drifting); one that stays lost is tried after twice, four and
   eight times as many frames, so a hidden object does not stall the sweep.

The order above is ``carried_first=False`` (the filter steps for every object on every
frame). Collection tracks ``carried_first`` (the default), which gives the same poses
at a third of the cost (benchmarks/bench_tracking.py). Per frame it runs:

- segmentation of the frame (one detector pass; the carried poses' projected origins seed
  the Hough voting, so the accumulator runs only for a class whose pixels point elsewhere);
- every carried pose rendered together (depth and mask alone), refined (one round on
  up to 1,000 depth points to a step of 1e-5: it was refined on an earlier frame),
  rendered again in colour and gated;
- for each object whose carried pose passed ``challenge_every`` frames in a row, a
  challenge: first a probe (:meth:`PoseRBPF.probe`: one particle at the carried pose, one
  RoI encoded); where its rotation lies within ``challenge_probe_deg`` of the carried one
  (up to the shape's symmetry) the carried pose stands, otherwise its filter steps below;
- for each object whose carried pose did not pass (the gate and the shape check, or
  the shape check alone: ``shape_holds``), or whose probe disagreed: its motion update (caught up from the frame its particles were last set in),
  its filter step, its pose refined and gated beside the poses kept, and the rule
  between it and the carried pose;
- re-initialization of the lost objects: those whose pose failed ``lost_after``
  frames in a row (a pose that passed the shape check alone is not a failure).

Skipped: the filter step of an object whose carried pose passed (its particles would
start again around that pose anyway) and the motion update of its particles. An object
whose look differs from its model (a product update) fails colour at every pose; its
pose confirmed by depth holds it, so it neither runs the filter every frame nor is
re-initialized every few frames (benchmarks/bench_tracking.py: the median update
0.40 → 0.19 s, the mean 1.21 → 0.36 s, the poses as before).

Judged alone, a frame is worth saving when every object's pose passed the gate
(:attr:`TrackedFrame.all_accepted`); the collection loop fuses the frames of a
scene instead (:mod:`selfpose.estimation.fusion`). ``filter_step=False`` tracks by forward
kinematics alone (the motion update, no image), to measure what the filter adds.
"""

from __future__ import annotations

import time
from collections.abc import Sequence
from dataclasses import dataclass, field, replace

import numpy as np

from selfpose.estimation.evaluation import Verdict, table_plane
from selfpose.estimation.initialization import ObjectPose, PoseInitializer
from selfpose.estimation.rbpf import PoseRBPF, with_depth
from selfpose.estimation.refine import RefineSettings
from selfpose.geometry import invert
from selfpose.objects.symmetry import symmetric_angle

TRACK_STAGES = ("motion", "segmentation", "filter", "verification", "reinitialization")


@dataclass(frozen=True)
class TrackSettings:
    """Tracking settings; the paper's process noise Σt, ΣR and PoseRBPF's 100 tracking particles by default."""

    particles: int = 100
    translation_noise_m: float = 0.015  # Σt
    rotation_noise_rad: float = 0.05  # ΣR
    steps_per_frame: int = 1
    lost_after: int = 3  # consecutive failed evaluations before an object is initialized again
    reinit_attempts: int = 2  # initializations per re-initialization (the sweep goes on meanwhile)
    reinit_budget_s: float = 10.0
    start_spread_px: float = 3.0  # particles around a verified pose when a track starts
    start_spread_m: float = 0.005
    filter_step: bool = True  # False: forward kinematics alone (no image), for measuring drift
    verify: bool = True  # refine and evaluate every frame (the collection loop needs it; speed benchmarks may not)
    follow_refinement: bool = True  # an accepted refinement moves the particles by its correction
    carry_verified: bool = True  # the last verified pose, moved by forward kinematics, competes with the filter's every frame
    switch_margin_m: float = 0.001  # the filter's passed pose replaces a passed carried one only with a depth error lower by this
    carried_first: bool = True  # the carried poses are checked first; only objects whose carried pose fails run the filter (see the module docstring)
    challenge_every: int = 4  # carried_first: a passing carried pose is still challenged every this many frames in a row (0: never)
    carried_refine_rounds: int | None = 1  # carried_first: refinement rounds of the carried poses, refined on an earlier frame (None: the verifier's 2)
    # carried_first: a carried pose was refined on an earlier frame, so one round on fewer depth points, to a looser step, keeps it
    # (benchmarks/bench_tracking.py, three runs: 3000 points to 1e-6 → 1000 to 1e-5, the median update 0.127 → 0.112 s, ADD-S 0.25 → 0.26 mm)
    carried_refine_points: int | None = 1000  # the most depth points a carried pose is refined on (None: the verifier's 3000)
    carried_refine_tolerance: float | None = 1e-5  # the step (rad + m) that ends a carried pose's refinement (None: the verifier's 1e-6)
    shape_holds: bool = True  # carried_first: a pose the shape check alone passed (colour failed) holds its object: kept without the filter as a verified one is, and not a failure toward re-initialization
    # carried_first: a challenge first probes (PoseRBPF.probe: one particle at the carried pose, the challenging filter's rotation
    # prior, one RoI encoded); where the probe's rotation lies within this angle of the carried one the carried pose stands and
    # the filter does not step (None: every challenge steps the filter)
    challenge_probe_deg: float | None = 15.0


@dataclass
class Track:
    """One object's tracking state: its filter, its latest pose and verdict, how often it was lost."""

    name: str
    filter: PoseRBPF | None
    pose: ObjectPose
    failures: int = 0  # consecutive failed evaluations
    reinitializations: int = 0
    started_by: str = ""  # how the current track began: the initialization's method ("detection", "global")
    T_base_obj: np.ndarray | None = None  # the last pose that passed the gate and the shape check, in the robot's base frame
    T_base_shape: np.ndarray | None = None  # the last pose that passed the shape check (carried while T_base_obj is None)
    T_base_particles: np.ndarray | None = None  # the camera (base frame) the filter's particles are expressed in (the motion update catches up from it)
    restart: np.ndarray | None = None  # carried_first: T_cam_obj (in that camera) the particles start again around before the filter's next step
    unchallenged: int = 0  # carried_first: frames in a row its carried pose passed without the filter competing

    @property
    def carried(self) -> np.ndarray | None:
        """The base-frame pose carried to the next frame: the last verified one, else the last shape-only one."""
        return self.T_base_obj if self.T_base_obj is not None else self.T_base_shape


@dataclass
class TrackedFrame:
    """What one update produced: per object the verified pose, which objects were re-initialized, time per stage (s)."""

    poses: dict[str, ObjectPose]
    reinitialized: list[str] = field(default_factory=list)
    carried: list[str] = field(default_factory=list)  # objects whose pose is their carried verified one (it beat the filter's)
    times: dict[str, float] = field(default_factory=lambda: dict.fromkeys(TRACK_STAGES, 0.0))

    @property
    def all_accepted(self) -> bool:
        return bool(self.poses) and all(p.accepted for p in self.poses.values())

    @property
    def total_time(self) -> float:
        return float(sum(self.times.values()))


class PoseTracker:
    """Tracks the objects of one scene; :meth:`start` from initialized poses, then :meth:`update` on every frame."""

    def __init__(self, initializer: PoseInitializer, settings: TrackSettings = TrackSettings(), seed: int = 0):
        self.initializer = initializer
        self.settings = settings
        self.seed = seed
        self.tracks: dict[str, Track] = {}
        self._T_base_cam: np.ndarray | None = None
        # ΣR is the rotation noise between frames: no extra blur at resampling (that one is for steps on one image)
        self._filter_settings = replace(initializer.settings.filter, particles=settings.particles, rotation_blur_passes=0)  # the initializer's encoder precision
        self._starts = 0
        self.probe_angles: list[tuple[str, float]] = []  # every challenge's probe: (object, degrees from the carried rotation)

    def start(self, poses: Sequence[ObjectPose], K: np.ndarray, T_base_cam: np.ndarray) -> None:
        """Begin tracking from initialized ``poses`` seen by a camera at ``T_base_cam`` (4, 4) with intrinsics ``K``.

        Objects without a pose are tracked as lost: the next update initializes them.
        """
        self.tracks = {}
        self._T_base_cam = np.asarray(T_base_cam, dtype=np.float64).copy()
        for p in poses:
            self.tracks[p.name] = self._new_track(p, K)

    def _new_track(self, pose: ObjectPose, K: np.ndarray, reinitializations: int = 0, T_base_obj: np.ndarray | None = None,
                   T_base_shape: np.ndarray | None = None) -> Track:
        """A track from an initialized ``pose``; ``T_base_obj``, ``T_base_shape``: the object's verified and shape-only base-frame poses so far (kept unless this one passed)."""
        if pose.verdict.rank == 3:
            T_base_obj = self._T_base_cam @ pose.T_cam_obj
        if pose.verdict.shape:
            T_base_shape = self._T_base_cam @ pose.T_cam_obj
        tr = Track(pose.name, None, pose, failures=0 if pose.accepted else self.settings.lost_after if pose.T_cam_obj is None else 1,
                   reinitializations=reinitializations, started_by=pose.method, T_base_obj=T_base_obj, T_base_shape=T_base_shape)
        if pose.T_cam_obj is not None:
            tr.filter = self._make_filter(tr)
            tr.filter.init_at(pose.T_cam_obj, K, spread_px=self.settings.start_spread_px, spread_m=self.settings.start_spread_m)
            tr.T_base_particles = self._T_base_cam.copy()
        return tr

    def _make_filter(self, tr: Track) -> PoseRBPF:
        """A fresh filter for ``tr``: RGB-D where the object's colour never passed but its shape did (colour alone cannot follow it)."""
        self._starts += 1
        shape_only = tr.T_base_obj is None and tr.T_base_shape is not None
        settings = with_depth(self._filter_settings) if shape_only else self._filter_settings
        return self.initializer.make_filter(tr.name, seed=self.seed * 100_003 + self._starts, settings=settings)

    @property
    def names(self) -> list[str]:
        return list(self.tracks)

    def update(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, hints: dict[str, np.ndarray] | None = None,
               table_z_m: float | None = None) -> TrackedFrame:
        """Track every object into a new frame (rgb (H, W, 3) uint8, depth (H, W) m, K (3, 3)) taken at ``T_base_cam`` (4, 4).

        ``hints``: per name, pixels known to be the object's where segmentation finds nothing (see PoseInitializer).
        ``table_z_m``: the table top's height in the base frame, where known: a pose sinking into it fails.
        """
        if self._T_base_cam is None:
            raise RuntimeError("start the tracker from initialized poses first")
        s = self.settings
        T_base_cam = np.asarray(T_base_cam, dtype=np.float64)
        if s.carried_first and s.verify and s.carry_verified:
            return self._update_carried_first(rgb, depth, K, T_base_cam, hints, table_z_m)
        init = self.initializer
        out = TrackedFrame(poses={})
        T_new_old = invert(T_base_cam) @ self._T_base_cam
        self._T_base_cam = T_base_cam.copy()
        names = self.names
        support = table_plane(T_base_cam, table_z_m) if table_z_m is not None else None

        t0 = time.perf_counter()
        for tr in self.tracks.values():
            if tr.filter is not None:
                tr.filter.move(T_new_old, K, s.translation_noise_m, s.rotation_noise_rad)
                tr.T_base_particles = T_base_cam.copy()
        out.times["motion"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        masks = init.segment(rgb, depth, names, hints, K=K, support=support)[1] if (s.filter_step or s.verify) else dict.fromkeys(names, (None, None))
        out.times["segmentation"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        results = self._filter_results(list(self.tracks), rgb, depth, K, masks)
        out.times["filter"] = time.perf_counter() - t0

        if s.verify:
            t0 = time.perf_counter()
            posed = [n for n in names if results[n].T_cam_obj is not None]
            init.verifier.verify(posed, results, rgb, depth, K, masks, support)
            if s.carry_verified:
                out.carried = self._compete(results, T_base_cam, rgb, depth, K, masks, support)
            self._follow(results, out.carried, K, T_base_cam)
            out.times["verification"] = time.perf_counter() - t0
        return self._finish(out, results, rgb, depth, K, T_base_cam, hints, support)

    def _update_carried_first(self, rgb, depth, K, T_base_cam: np.ndarray, hints, table_z_m) -> TrackedFrame:
        """One update as collection runs it: the carried poses first, the filter only for the objects whose carried pose failed.

        Per frame: segmentation; every carried pose (the last verified one, by forward
        kinematics) rendered together, refined and gated. An object whose carried pose
        passed the gate and the shape check keeps it, and its filter is skipped: the
        particles would start again around that pose anyway (the rule keeps a passed
        carried pose unless the filter's explains the depth clearly better, which on the
        benchmark's sweep never happened), except every ``challenge_every``-th frame in a
        row, when it is challenged (a wrong pose that passes the gate would otherwise stay
        for good): a probe of one particle at the carried pose (:meth:`_probe_agrees`), and
        where the probe finds another rotation the filter competes all the same. For the
        others (no carried pose, or it failed, or the probe disagreed): the motion update of their particles, the filter step, the
        filter's pose refined and gated beside the poses kept, and :func:`better_candidate`
        between it and the carried one. Then re-initialization of the lost objects.
        """
        s, init = self.settings, self.initializer
        out = TrackedFrame(poses={})
        self._T_base_cam = T_base_cam.copy()
        names = self.names
        support = table_plane(T_base_cam, table_z_m) if table_z_m is not None else None

        carried: dict[str, ObjectPose] = {}
        for n, tr in self.tracks.items():
            if tr.carried is not None:
                carried[n] = ObjectPose(n, invert(T_base_cam) @ tr.carried, Verdict.failed("not evaluated"), method=tr.started_by)

        t0 = time.perf_counter()  # the carried poses explain their objects' pixels for those found from depth
        masks = init.segment(rgb, depth, names, hints, K=K, support=support, known={n: c.T_cam_obj for n, c in carried.items()})[1]
        out.times["segmentation"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        if carried:
            init.verifier.verify(list(carried), carried, rgb, depth, K, masks, support, rounds=s.carried_refine_rounds, refine=self._carried_refine())
        held = [n for n, c in carried.items() if self._holds(c.verdict)]
        due = [n for n in held if s.challenge_every and self.tracks[n].unchallenged + 1 >= s.challenge_every]
        probed = [n for n in due if self._probe_agrees(self.tracks[n], carried[n], rgb, depth, K, masks[n][1])]
        kept = {n: carried[n] for n in held if n not in due or n in probed}
        out.times["verification"] = time.perf_counter() - t0

        rest = [n for n in names if n not in kept]
        t0 = time.perf_counter()
        for n in rest:
            self._catch_up(self.tracks[n], K, T_base_cam)
        out.times["motion"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        results = {**kept, **self._filter_results(rest, rgb, depth, K, masks)}
        out.times["filter"] = time.perf_counter() - t0

        t0 = time.perf_counter()
        posed = [n for n in rest if results[n].T_cam_obj is not None]
        if posed:
            init.verifier.verify(posed, results, rgb, depth, K, masks, support)
        out.carried = list(kept)
        for n in rest:
            if n in carried and better_candidate(results[n], carried[n], s.switch_margin_m) is carried[n]:
                r, c = results[n], carried[n]
                c.T_filter, c.filter_score = r.T_filter, r.filter_score  # what the filter said, as when it competed every frame
                c.times = {k: r.times.get(k, 0.0) + c.times.get(k, 0.0) for k in c.times}
                results[n] = c
                out.carried.append(n)
        won_late = [n for n in out.carried if n not in kept]
        if won_late:
            init.verifier.check_intersections([n for n in results if n not in out.carried], results)
        for n in out.carried:  # the particles start again around the carried pose, when next needed
            tr = self.tracks[n]
            tr.restart, tr.T_base_particles = results[n].T_cam_obj.copy(), T_base_cam.copy()
        for n, tr in self.tracks.items():
            tr.unchallenged = tr.unchallenged + 1 if n in kept and n not in probed else 0
        for n in rest:
            r, tr = results[n], self.tracks[n]
            if n not in out.carried and s.follow_refinement and r.accepted and r.T_filter is not None:
                tr.filter.translate(r.T_cam_obj[:3, 3] - r.T_filter[:3, 3], K)
        out.times["verification"] += time.perf_counter() - t0
        return self._finish(out, results, rgb, depth, K, T_base_cam, hints, support)

    def _probe_agrees(self, tr: Track, pose: ObjectPose, rgb, depth, K, mask) -> bool:
        """Whether a challenge's probe confirms the carried ``pose``: the rotation a filter restarted there (with the
        spread :meth:`_catch_up` gives it) would find in its first step lies within ``challenge_probe_deg`` of it, up to
        the shape's symmetry (a can's spin about its axis is no disagreement)."""
        limit = self.settings.challenge_probe_deg
        if limit is None or tr.filter is None:
            return False
        est = tr.filter.probe(pose.T_cam_obj, rgb, depth, K, mask, rotation_sigma_rad=self._restart_sigma(tr.filter))
        degrees = float(np.degrees(symmetric_angle(est.T_cam_obj[:3, :3], pose.T_cam_obj[:3, :3], self.initializer.perception.models[tr.name])))
        self.probe_angles.append((tr.name, degrees))
        return degrees <= limit

    def _restart_sigma(self, filt: PoseRBPF) -> float:
        """The rotation spread (rad) of a filter restarted at a carried pose: one grid step and one motion update's ΣR together."""
        return float(np.hypot(filt.grid.step, self.settings.rotation_noise_rad))

    def _carried_refine(self) -> RefineSettings:
        """The refinement of the carried poses: the verifier's, with ``carried_refine_points`` and ``carried_refine_tolerance`` where set."""
        s, base = self.settings, self.initializer.verifier.refine_settings
        return replace(base, max_points=base.max_points if s.carried_refine_points is None else s.carried_refine_points,
                       tolerance=base.tolerance if s.carried_refine_tolerance is None else s.carried_refine_tolerance)

    def _holds(self, verdict: Verdict) -> bool:
        """carried_first: whether a verdict holds its object (a carried pose kept without the filter, no failure toward
        re-initialization): the gate and the shape check passed, or (``shape_holds``) the shape check alone."""
        return verdict.rank == 3 or (self.settings.shape_holds and verdict.shape)

    def _catch_up(self, tr: Track, K, T_base_cam: np.ndarray) -> None:
        """Bring a filter skipped since its carried pose last won up to this frame.

        Its particles start around that pose as this camera sees it (forward kinematics),
        spread as a track's start and one motion update spread them together (Σt added to
        the start's spread, ΣR to the rotations' one grid step): the distribution of a start
        in the old camera moved by one update, without shifting every particle's rotation
        grid (the motion update's cost, about 45 ms an object). A filter that stepped on an
        earlier frame and was not restarted since gets its motion update.
        """
        s = self.settings
        if tr.restart is not None:
            if tr.filter is None:  # lost, and found again where it was verified
                tr.filter = self._make_filter(tr)
            T = invert(T_base_cam) @ tr.T_base_particles @ tr.restart
            px_per_m = float(K[0, 0]) / max(float(T[2, 3]), 0.05)
            tr.filter.init_at(T, K, spread_px=float(np.hypot(s.start_spread_px, s.translation_noise_m * px_per_m)),
                              spread_m=float(np.hypot(s.start_spread_m, s.translation_noise_m)),
                              rotation_sigma_rad=self._restart_sigma(tr.filter))
            tr.restart = None
        elif tr.filter is not None and tr.T_base_particles is not None:
            tr.filter.move(invert(T_base_cam) @ tr.T_base_particles, K, s.translation_noise_m, s.rotation_noise_rad)
        tr.T_base_particles = T_base_cam.copy()

    def _filter_results(self, names: Sequence[str], rgb, depth, K, masks) -> dict[str, ObjectPose]:
        """The filter's estimate of each of ``names`` (a step on the frame, or the particles alone without ``filter_step``); lost ones unposed."""
        s = self.settings
        results: dict[str, ObjectPose] = {}
        for n in names:
            tr = self.tracks[n]
            if tr.filter is None:
                results[n] = ObjectPose(n, None, Verdict.failed("lost"), method=tr.started_by)
                continue
            if s.filter_step:
                for _ in range(s.steps_per_frame):
                    est = tr.filter.step(rgb, depth, K, masks[n][1])
            else:
                est = tr.filter.estimate(K)
            results[n] = ObjectPose(n, est.T_cam_obj, Verdict.failed("not evaluated"), method=tr.started_by, T_filter=est.T_cam_obj, filter_score=est.score)
        return results

    def _follow(self, results: dict[str, ObjectPose], carried: list[str], K, T_base_cam: np.ndarray) -> None:
        """The particles follow the winner: around the carried pose where it won, else by the accepted refinement's correction."""
        s = self.settings
        for n, tr in self.tracks.items():
            r = results[n]
            if n in carried:
                if tr.filter is None:  # lost, and found again where it was verified
                    tr.filter = self._make_filter(tr)
                tr.filter.init_at(r.T_cam_obj, K, spread_px=s.start_spread_px, spread_m=s.start_spread_m)
                tr.T_base_particles = T_base_cam.copy()
            elif s.follow_refinement and r.accepted and r.T_filter is not None:
                tr.filter.translate(r.T_cam_obj[:3, 3] - r.T_filter[:3, 3], K)

    def _finish(self, out: TrackedFrame, results: dict[str, ObjectPose], rgb, depth, K, T_base_cam, hints, support) -> TrackedFrame:
        """Update each track from its result, re-initialize the lost objects, return the frame."""
        for n, tr in self.tracks.items():
            tr.pose = results[n]
            held = results[n].accepted or (self.settings.carried_first and self._holds(results[n].verdict))  # a pose confirmed by depth alone is not lost
            tr.failures = 0 if held else tr.failures + 1
            if results[n].verdict.rank == 3:
                tr.T_base_obj = T_base_cam @ results[n].T_cam_obj
            if results[n].verdict.shape:
                tr.T_base_shape = T_base_cam @ results[n].T_cam_obj
        if self.settings.verify:
            self._reinitialize(out, results, rgb, depth, K, hints, support)
        out.poses = results
        return out

    def _compete(self, results: dict[str, ObjectPose], T_base_cam: np.ndarray, rgb, depth, K, masks, support=None) -> list[str]:
        """Refine and gate every carried verified pose (all rendered together); where one is the better candidate it replaces the filter's.

        Returns the names whose carried pose won. A filter's pose that won is then checked
        against the carried winners for interpenetration (it fails if it sits inside one).
        """
        carried = {n: invert(T_base_cam) @ tr.carried for n, tr in self.tracks.items() if tr.carried is not None}
        if not carried:
            return []
        candidates = dict(results)
        for n, T in carried.items():
            r = results[n]
            candidates[n] = ObjectPose(n, T, Verdict.failed("not evaluated"), method=r.method, T_filter=r.T_filter, filter_score=r.filter_score)
        self.initializer.verifier.verify(list(carried), candidates, rgb, depth, K, masks, support)
        won = [n for n in carried if better_candidate(results[n], candidates[n], self.settings.switch_margin_m) is candidates[n]]
        for n in won:
            r, c = results[n], candidates[n]
            c.times = {k: r.times.get(k, 0.0) + c.times.get(k, 0.0) for k in c.times}
            results[n] = c
        if won:
            self.initializer.verifier.check_intersections([n for n in results if n not in won], results)
        return won

    def _reinitialize(self, out: TrackedFrame, results: dict[str, ObjectPose], rgb, depth, K, hints=None, support=None) -> None:
        # an object that stays lost is tried less and less often: lost_after, then twice, four, eight times as many frames
        lost = [n for n, tr in self.tracks.items() if tr.failures >= self.settings.lost_after * 2 ** min(tr.reinitializations, 3)]
        if not lost:
            return
        t0 = time.perf_counter()
        budget = replace(self.initializer.settings, max_attempts=self.settings.reinit_attempts, time_budget_s=self.settings.reinit_budget_s)
        tracked = {n: r for n, r in results.items() if n not in lost and r.accepted}  # they explain occlusion; a new pose inside one fails
        fresh = self.initializer(rgb, depth, K, lost, hints=hints, settings=budget, fixed=tracked, support=support)
        for p in fresh:
            old = self.tracks[p.name]
            self.tracks[p.name] = self._new_track(p, K, old.reinitializations + 1, old.T_base_obj, old.T_base_shape)
            results[p.name] = p
        out.reinitialized = lost
        out.times["reinitialization"] = time.perf_counter() - t0


def better_candidate(filtered: ObjectPose, carried: ObjectPose, switch_margin_m: float = 0.001) -> ObjectPose:
    """The tracker's rule between the filter's refined pose and the carried verified one (both gated on the same frame).

    The higher :attr:`Verdict.rank` wins (the gate and the shape check, the shape check
    alone, the gate alone, neither). Between two of the same rank the carried one
    stays unless the filter's depth error e is lower by ``switch_margin_m`` metres: in a
    static scene the carried pose is what the depth confirmed before, so the filter must
    explain the new depth clearly better to replace it. When both failed, the filter's
    stands (its failure counts toward re-initialization).
    """
    rf, rc = filtered.verdict.rank, carried.verdict.rank
    if rf != rc:
        return filtered if rf > rc else carried
    if rc == 0:
        return filtered
    return filtered if filtered.verdict.depth_error_m < carried.verdict.depth_error_m - switch_margin_m else carried
