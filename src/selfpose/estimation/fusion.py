"""Scene fusion: one pose per object per static scene, from every view that verified it (labels that hold across views).

Between two interactions nothing on the table moves, so each object has one
pose ``T_base_obj`` in the robot's base frame, seen from the 20–30 way points of
the sweep, whose camera poses ``T_base_cam`` forward kinematics gives to a few
millimetres. Each view whose single-frame gate and shape check passed the
object gives a candidate ``T_base_cam · T_cam_obj``. A wrong pose that fits one frame's depth
does not fit views spread over 100° of azimuth; fusion uses that:

1. **consensus**: the distance between two candidates is their shape distance
   (the symmetric ADD-S of the model's points, so a can's free spin about its
   axis or a brick's symmetry is no disagreement, bounded below by the centres'
   distance, :func:`shape_distance`); every candidate is a
   hypothesis, its inliers the candidates within ``inlier_m`` (above the FK
   error, below a wrong pose), and the hypothesis with the most inliers wins
   (ties: the smallest summed distance): RANSAC over the candidates themselves;
   The fused pose starts from the inlier closest to all others in ADD
   (:func:`rotation_medoid`): inliers may differ by a rotation the shape hides
   but the texture shows (a box turned 180°), and the majority's orientation wins;
2. **acceptance**: at least ``min_inliers`` inliers, more than
   ``min_inlier_share`` of the candidates (no majority, no label), and inlier
   views whose directions, seen from the object, span at least
   ``min_spread_deg`` (a wrong pose can fit a narrow fan of views);
   an object colour cannot judge votes instead over every view whose pose passed
   the shape check (:func:`selfpose.estimation.evaluation.shape_check`: depth
   alone), as a **shape-only** object, accepted only as below and with its
   silhouette too. Colour cannot judge an object in a scene when its colour
   candidates gave no accepted consensus and they are fewer than
   ``max_colour_share`` of its shape candidates (a look that differs from the
   model, a product update, puts colour's s near the threshold at every pose, so
   it passes a few poses, right and wrong, by chance);
3. **one joint refinement** of every accepted object's base-frame pose against
   the depth of all its inlier views, with a small correction of every view's
   camera pose, shared by all objects of that view: one correction C that every
   view shares (the hand-eye calibration's error, prior σ ``hand_eye_sigma_m``,
   ``hand_eye_sigma_rad``) and a small one D_v per view (the joints' readings,
   σ ``view_sigma_m``, ``view_sigma_rad``), T_base_cam^v = FK_v · C · D_v:

       E = Σ_v Σ_o Σ_i ρ(SDF_o(T_obj_base · FK_v · C · D_v · p_i)) + priors on C and every D_v

   (ρ Huber with corner c, p_i the view's depth points of the object): a factor graph, solved by gtsam's Levenberg–Marquardt
   with the SDF's analytic gradients (:func:`solve_scene`; chosen over a
   hand-written solver and scipy by measurement, docs/collection.md);
4. **explanation**: every fused object rendered together in every view; in a
   view where an object is visible, its fused pose explains the view when its
   depth agrees (:func:`selfpose.estimation.evaluation.depth_agreement`: 80%
   of its pixels within 2 cm, the mean error, each clipped at 2 cm, at most
   1 cm; clipped at 2 cm, not 10: a pose a few millimetres off in the camera
   shifts the rim of a mug's opening, where the depth jumps by centimetres, and
   a mean clipped at 10 cm failed such views at 10 mm while 92% of their pixels
   agreed).
   An object whose fused pose explains fewer than ``min_explained_share`` of
   the views that verified it is refused. The others are labelled in every view
   their pose explains, views the single-frame gate failed included. Depth holes
   (a metal lid) count neither way, and a view the pose does not explain (the
   metal can at angles where the sensor's depth on it is off) is not labelled.
   A shape-only object explains a view only when its rendered silhouette also
   covers what stands on the table there (the view's ``foreground``, less the
   other objects' rendered pixels, the blobs it touches) with IoU ≥
   ``silhouette_min_iou``: depth agreement alone lets a pose that shows only part
   of the object pass, the silhouette does not. Every fused object must cover
   what stands there too, over the views it explains: the median IoU of its
   rendered pixels that have depth with the foreground blobs they touch (less
   the other objects' rendered pixels) at least ``min_coverage_iou``. Depth over
   the rendered pixels cannot see a pose too small for what stands there: a
   pudding box turned 90° so that its 89 mm side stood where its 110 mm side
   stands passed depth in 20 of 28 views and was labelled 12 mm off (median
   IoU 0.81; labels within 4 mm: 0.89–1.00, the metal can's 0.90, docs/collection.md).
5. **turns**: that pudding box fits every view's depth, and a colour gate near its
   threshold passed it in 14 views of 30 (its 0.857 coverage passed too). Every
   accepted object whose median coverage leaves room is tried turned by a quarter,
   half and three-quarter turn about each of its axes (the turns its shape shows),
   each refined and explained as above; a turn that step 4 accepts, that explains as
   many views and covers what stands there by ``turn_min_gain`` more replaces the
   pose (:meth:`SceneFusion.turn`).

Nothing here sees the truth: candidates come from the tracker, depth and camera
poses from the robot.
"""

from __future__ import annotations

import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field, replace

import cv2
import gtsam
import numpy as np
from scipy.spatial import cKDTree

from selfpose.estimation.evaluation import depth_agreement
from selfpose.estimation.refine import object_points
from selfpose.geometry import backproject, invert, make_transform
from selfpose.objects.model import ObjectModel
from selfpose.rotations import rot_x, rot_y, rot_z


@dataclass(frozen=True)
class FusionSettings:
    """Scene fusion's settings; distances in metres, angles in degrees or radians as named."""

    inlier_m: float = 0.015  # shape distance to the hypothesis: above the FK / hand-eye error (~5 mm), below a wrong pose
    min_inliers: int = 3
    min_inlier_share: float = 0.5  # inliers must be more than this share of the candidates (a majority)
    min_spread_deg: float = 15.0  # the inlier views' directions, seen from the object, must span this
    refine: bool = True
    rounds: int = 2  # re-select each view's points around the refined poses this many times in all
    iterations: int = 15  # Levenberg–Marquardt steps per round
    margin_m: float = 0.02  # a view's points of an object: rendered there and |D − D̂| < margin (as the single-frame refinement)
    huber_m: float = 0.002
    points_per_view: int = 400  # per object and view, evenly subsampled
    edge_px: int = 2  # the rendered silhouette's rim, where pixels mix object and background, gives no points
    table_clearance_m: float = 0.005  # points this close to the table top are the table's
    hand_eye_sigma_m: float = 0.005  # prior on the camera correction every view shares: the hand-eye calibration's error
    hand_eye_sigma_rad: float = 0.01
    view_sigma_m: float = 0.002  # prior on each view's own correction on top of it: the joints' readings
    view_sigma_rad: float = 0.003
    max_depth_error_m: float = 0.01  # a view is explained when the fused pose's mean |D − D̂| (each clipped at margin_m) is at most this ...
    min_agreement: float = 0.8  # ... and this share of its visible pixels agrees within margin_m
    min_visible_px: int = 80  # fewer visible rendered pixels: the object does not count as seen in that view
    min_explained_share: float = 0.8  # of the views that verified an object (its inliers), the share its fused pose must explain
    shape_points: int = 300  # model points for the shape distance
    shape_only: bool = True  # objects colour cannot judge vote over the views that passed their shape check
    max_colour_share: float = 0.5  # ... when their colour candidates gave no consensus and are fewer than this share of them
    silhouette_min_iou: float = 0.7  # a shape-only object's rendered silhouette against the foreground blobs it touches, per view
    min_coverage_iou: float = 0.85  # every fused object: the median over the views it explains of that IoU (its pixels with depth)
    turns: bool = True  # every accepted object's pose against itself turned by 90°, 180°, 270° about each of its axes (step 5)
    turn_min_gain: float = 0.04  # a turned pose replaces it when its median coverage is this much higher, explaining as many views
    turn_same_m: float = 0.003  # a turn within this shape distance of the pose, or of a turn tried before, is the same shape (not tried)


@dataclass
class SceneView:
    """One buffered frame of a static scene: depth (H, W) m, intrinsics K (3, 3), ``T_base_cam`` (4, 4) from forward kinematics.

    ``candidates`` maps object names to the ``T_cam_obj`` (4, 4) that the single-frame
    gate and the shape check passed in this view (objects they failed are absent); ``shape_candidates`` those
    that passed the shape check (depth alone), whatever colour said. ``foreground`` (H, W)
    bool: the pixels standing on the table (None: unknown; then no shape-only object is
    explained in this view).
    """

    depth: np.ndarray
    K: np.ndarray
    T_base_cam: np.ndarray
    candidates: dict[str, np.ndarray] = field(default_factory=dict)
    shape_candidates: dict[str, np.ndarray] = field(default_factory=dict)
    foreground: np.ndarray | None = None


@dataclass
class FusedObject:
    """What fusion decided for one object: its base-frame pose (None: refused, with ``reason``), the views behind it."""

    name: str
    T_base_obj: np.ndarray | None
    candidates: int  # views whose candidate it voted over (gate and shape check; the shape check alone for a shape-only object)
    inliers: list[int]  # view indices agreeing with the consensus
    spread_deg: float  # of the inlier views' directions
    explained: list[int] = field(default_factory=list)  # views where the fused pose explains the depth (its labels)
    seen: int = 0  # views where the fused pose is visible
    reason: str = ""  # why it was refused ("" if fused)
    shape_only: bool = False  # it voted over the shape check alone (colour could not judge it in this scene)
    coverage: list[float] = field(default_factory=list)  # per explained view with a known foreground: the IoU of its measured silhouette
    turned: str = ""  # the turn of its voted pose that fusion kept instead (step 5, e.g. "90° about x"); "" if none

    @property
    def median_coverage(self) -> float:
        """The median of ``coverage`` (0 when no explained view had a foreground)."""
        return float(np.median(self.coverage)) if self.coverage else 0.0

    @property
    def fused(self) -> bool:
        return self.T_base_obj is not None and not self.reason


@dataclass
class SceneFusionResult:
    """Per object its :class:`FusedObject`; per view the corrected camera pose ``T_base_cam`` (4, 4); time per stage (s)."""

    objects: dict[str, FusedObject]
    T_base_cams: list[np.ndarray]
    times: dict[str, float]

    def labels(self, view: int) -> list[tuple[str, np.ndarray]]:
        """(name, T_cam_obj) of every fused object the fused pose explains in ``view``, in its corrected camera."""
        T_cam_base = invert(self.T_base_cams[view])
        return [(n, T_cam_base @ o.T_base_obj) for n, o in self.objects.items() if o.fused and view in o.explained]


def shape_distance(points: np.ndarray, T_a: np.ndarray, T_b: np.ndarray) -> float:
    """How far apart two poses ``T_a``, ``T_b`` (4, 4) put the shape (m): the larger of the centres' distance and the symmetric ADD-S.

    ADD-S (the mean closest-point distance of the model points (N, 3), both ways) is
    zero for two poses related by a symmetry of the shape, so a rotation the shape
    does not show (a can about its axis) is no disagreement; but it understates a
    shift (a can moved 3 cm sideways: 13 mm), so the distance of the model origins,
    which the catalog puts at the shape's centre, bounds it from below.
    """
    pa = points @ T_a[:3, :3].T + T_a[:3, 3]
    pb = points @ T_b[:3, :3].T + T_b[:3, 3]
    adds = 0.5 * float(cKDTree(pa).query(pb)[0].mean() + cKDTree(pb).query(pa)[0].mean())
    return max(adds, float(np.linalg.norm(T_a[:3, 3] - T_b[:3, 3])))


def consensus(poses: np.ndarray, points: np.ndarray, inlier_m: float) -> tuple[int, list[int]]:
    """The candidate (index into ``poses`` (N, 4, 4)) with the most others within ``inlier_m`` shape distance, and those inliers (itself included).

    Ties go to the smallest summed distance to its inliers. ``points`` (M, 3) are model points.
    """
    n = len(poses)
    d = np.zeros((n, n))
    for i in range(n):
        for j in range(i + 1, n):
            d[i, j] = d[j, i] = shape_distance(points, poses[i], poses[j])
    inside = d < inlier_m
    count = inside.sum(1)
    spread = np.where(inside, d, 0.0).sum(1)
    best = int(np.lexsort((spread, -count))[0])
    return best, [int(j) for j in np.nonzero(inside[best])[0]]


def rotation_medoid(poses: np.ndarray, points: np.ndarray) -> int:
    """The pose (index into ``poses`` (N, 4, 4)) with the smallest summed ADD to the others: the majority's orientation.

    The consensus agrees on the shape; its inliers may still differ by a rotation
    the shape hides but the texture shows (a box turned 180°). The fused pose starts
    from the candidate closest to all others with every point told apart (ADD, not
    ADD-S), so a minority turned by a hidden symmetry does not pick the orientation.
    """
    p = np.stack([points @ T[:3, :3].T + T[:3, 3] for T in poses])  # (N, M, 3)
    d = np.linalg.norm(p[:, None] - p[None], axis=-1).mean(-1)  # (N, N) ADD
    return int(np.argmin(d.sum(1)))


def view_spread_deg(T_base_obj: np.ndarray, T_base_cams: Sequence[np.ndarray]) -> float:
    """The largest angle (degrees) between two viewing directions, object centre → camera centre, of the given views."""
    c = np.array([T[:3, 3] for T in T_base_cams]) - T_base_obj[:3, 3]
    c /= np.linalg.norm(c, axis=1, keepdims=True)
    return float(np.degrees(np.arccos(np.clip(c @ c.T, -1.0, 1.0)).max())) if len(c) > 1 else 0.0


class SceneFusion:
    """Fuses the buffered views of one static scene (see the module docstring); one per collector, reused across scenes."""

    def __init__(self, models: Mapping[str, ObjectModel], sdfs, renderer, settings: FusionSettings = FusionSettings(), table_z_m: float | None = None,
                 foreground_height_m: float | None = None):
        """``models``: name → model; ``sdfs``: name → :class:`SignedDistanceField` (a mapping or a callable); ``renderer``: the system's.

        ``table_z_m``: the height of the table top in the base frame, where known (the
        Workspace's centre); depth points within ``table_clearance_m`` of it are the table's,
        not an object's, and stay out of the refinement. ``foreground_height_m``: how high
        above it a point must stand to be in the views' foregrounds (the collector's
        :class:`~selfpose.collect.tabletop.TabletopSettings`); a rendered silhouette is cut
        the same way before it is compared with them, so that a low object (a banana on its
        side, whose lowest centimetre the camera sees) is not judged by pixels the
        foreground leaves out by construction (at its true pose: IoU 0.67 uncut, 0.90 cut).
        """
        self.table_z_m = table_z_m
        self.foreground_height_m = foreground_height_m
        self.models = dict(models)
        self._sdf = sdfs if callable(sdfs) else sdfs.__getitem__
        self.renderer = renderer
        self.settings = settings
        self._points: dict[str, np.ndarray] = {}

    def shape_points(self, name: str) -> np.ndarray:
        if name not in self._points:
            v = np.asarray(self.models[name].vertices, dtype=np.float64)
            self._points[name] = v[np.linspace(0, len(v) - 1, min(len(v), self.settings.shape_points)).astype(np.int64)]
        return self._points[name]

    def __call__(self, views: Sequence[SceneView], names: Sequence[str]) -> SceneFusionResult:
        """Fuse ``views`` of the objects ``names``; every name gets a :class:`FusedObject`, fused or refused with its reason."""
        s = self.settings
        times = dict.fromkeys(("consensus", "refinement", "explanation", "turns"), 0.0)
        t0 = time.perf_counter()
        objects = {n: self.vote(n, views) for n in names}
        times["consensus"] = time.perf_counter() - t0
        T_base_cams = [np.asarray(v.T_base_cam, dtype=np.float64).copy() for v in views]
        t0 = time.perf_counter()
        if s.refine and any(o.fused for o in objects.values()):
            self._refine(views, objects, T_base_cams)
        times["refinement"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        accepted = [n for n, o in objects.items() if o.fused]
        self._explain(views, objects, T_base_cams)
        times["explanation"] = time.perf_counter() - t0
        t0 = time.perf_counter()
        if s.turns:
            for n in accepted:
                objects[n] = self.turn(views, objects, T_base_cams, n)
        times["turns"] = time.perf_counter() - t0
        return SceneFusionResult(objects, T_base_cams, times)

    # -- 1, 2: consensus and acceptance -------------------------------------------------------------

    def vote(self, name: str, views: Sequence[SceneView]) -> FusedObject:
        """Steps 1 and 2 for one object: the consensus of its candidates and whether it is accepted (a :class:`FusedObject` before refinement)."""
        s = self.settings
        colour = self._vote(name, views, shape_only=False)
        shaped = sum(name in v.shape_candidates for v in views)
        if s.shape_only and not colour.fused and shaped and colour.candidates < s.max_colour_share * shaped:
            return self._vote(name, views, shape_only=True)
        return colour

    def _vote(self, name: str, views: Sequence[SceneView], shape_only: bool) -> FusedObject:
        s = self.settings
        idx = [i for i, v in enumerate(views) if name in (v.shape_candidates if shape_only else v.candidates)]
        if not idx:
            return FusedObject(name, None, 0, [], 0.0, reason="no view verified it, nor its shape", shape_only=shape_only)
        poses = np.array([views[i].T_base_cam @ (views[i].shape_candidates if shape_only else views[i].candidates)[name] for i in idx])
        points = self.shape_points(name)
        best, inl = consensus(poses, points, s.inlier_m)
        inliers = [idx[j] for j in inl]
        start = rotation_medoid(poses[inl], points)
        spread = view_spread_deg(poses[best], [views[i].T_base_cam for i in inliers])
        out = FusedObject(name, poses[inl][start], len(idx), inliers, spread, shape_only=shape_only)
        if len(inliers) < s.min_inliers:
            out.reason = f"too few views agree ({len(inliers)} of {len(idx)} < {s.min_inliers})"
        elif len(inliers) <= s.min_inlier_share * len(idx):
            out.reason = f"no majority: {len(inliers)} of {len(idx)} views agree"
        elif spread < s.min_spread_deg:
            out.reason = f"the agreeing views span {spread:.0f}° < {s.min_spread_deg:g}°"
        return out

    # -- 3: the joint refinement --------------------------------------------------------------------

    def view_points(self, views, objects, T_base_cams) -> dict[tuple[int, str], np.ndarray]:
        """Per (view, object) the camera-frame depth points (N, 3) of the object at its current fused pose (inlier views only)."""
        s = self.settings
        fused = [n for n, o in objects.items() if o.fused]
        out = {}
        for v, view in enumerate(views):
            here = [n for n in fused if v in objects[n].inliers]
            if not here:
                continue
            render, ids = self._render(view, fused, objects, T_base_cams[v])
            for n in here:
                visible = cv2.erode((render.mask == ids[n]).astype(np.uint8), np.ones((2 * s.edge_px + 1,) * 2, np.uint8)).astype(bool)
                pts = object_points(view.depth, view.K, visible, visible, render.depth, s.margin_m)
                if self.table_z_m is not None and len(pts):  # the table around the object's foot is within the margin too
                    z = pts @ T_base_cams[v][2, :3] + T_base_cams[v][2, 3]
                    pts = pts[z > self.table_z_m + s.table_clearance_m]
                if len(pts) > s.points_per_view:
                    pts = pts[np.linspace(0, len(pts) - 1, s.points_per_view).astype(np.int64)]
                if len(pts) >= 10:
                    out[v, n] = pts
        return out

    def _refine(self, views, objects, T_base_cams) -> None:
        s = self.settings
        fused = [n for n, o in objects.items() if o.fused]
        T_obj = {n: objects[n].T_base_obj.copy() for n in fused}
        T_fk = [T.copy() for T in T_base_cams]
        for _ in range(s.rounds):
            pts = self.view_points(views, objects, T_base_cams)
            if not pts:
                return
            cams = sorted({v for v, _ in pts})
            solve_scene(pts, T_obj, T_base_cams, T_fk, cams, self._sdf, s)
            for n in fused:
                objects[n].T_base_obj = T_obj[n].copy()

    # -- 4: explanation ---------------------------------------------------------------------------

    def _explain(self, views, objects, T_base_cams, only: str | None = None) -> None:
        """Step 4 for every object (``only``: for that one alone, the others rendered where they are); in place."""
        placed = [n for n, o in objects.items() if o.T_base_obj is not None]  # refused ones still occlude
        judged = placed if only is None else [only]
        for v, view in enumerate(views):
            if not placed:
                break
            render, ids = self._render(view, placed, objects, T_base_cams[v])
            for n in judged:
                self._judge(view, v, render, ids[n], objects[n])
        for n in objects if only is None else [only]:
            self._decide(objects[n])

    def _judge(self, view: SceneView, v: int, render, own_id: int, o: FusedObject) -> None:
        """Whether ``o``'s rendered pose explains view ``v`` (step 4); counts it in ``o.seen``, ``o.explained``, ``o.coverage``."""
        s = self.settings
        measured = (render.mask == own_id) & (view.depth > 0)  # depth holes (a metal lid) neither agree nor disagree
        if measured.sum() < s.min_visible_px:
            return
        o.seen += 1
        error, agreement = depth_agreement(view.depth, render.depth, measured, s.margin_m, clip_m=s.margin_m)
        if error <= s.max_depth_error_m and agreement >= s.min_agreement and (not o.shape_only or self._silhouette_fits(view, render, own_id)):
            o.explained.append(v)
            if view.foreground is not None:
                o.coverage.append(self._coverage(view, render, own_id))

    def _decide(self, o: FusedObject) -> None:
        """Refuse an accepted ``o`` whose pose explains too few of its views or leaves what stands there uncovered (step 4)."""
        s = self.settings
        own = [v for v in o.inliers if v in o.explained]
        if o.fused and len(own) < s.min_explained_share * len(o.inliers):
            what = "depth and silhouette" if o.shape_only else "depth"
            o.reason = f"the fused pose explains the {what} in {len(own)} of the {len(o.inliers)} views that verified it"
        elif o.fused and o.coverage and o.median_coverage < s.min_coverage_iou:
            o.reason = (f"the fused pose leaves what stands there uncovered: its silhouette's IoU with it is "
                        f"{o.median_coverage:.2f} (median of {len(o.coverage)} views) < {s.min_coverage_iou:g}")

    # -- 5: the turns ----------------------------------------------------------------------------------

    def turn(self, views, objects, T_base_cams, name: str) -> FusedObject:
        """Step 5: ``name``'s fused object, or the same with its pose turned about one of the model's axes where that covers what stands there better.

        A box whose sides differ by a couple of centimetres fits the depth of every
        view turned 90° too (each face the camera sees where it is, the box shifted by
        half their difference), and a colour gate near its threshold (a look that
        differs from the model) passes it. What tells the two apart is the silhouette:
        the turned box leaves a strip of what stands there uncovered. Each quarter,
        half and three-quarter turn about the model's x, y, z that the shape shows (its
        shape distance from the pose and from every turn tried before at least
        ``turn_same_m``: a box's half turns, a can's turns about its axis, the foam
        brick's swap of its 51 and 52 mm sides are not tried) is refined against the
        same views (cameras as corrected, their corrections not kept) and explained as
        in step 4. The turn with the highest median coverage replaces the pose when
        step 4 accepts it, it explains at least as many views and its coverage is at
        least ``turn_min_gain`` higher (a right pose is not flipped on noise); a pose
        whose coverage is within ``turn_min_gain`` of 1 is kept without trying any.
        """
        s = self.settings
        voted = best = objects[name]
        if voted.T_base_obj is None or voted.median_coverage + s.turn_min_gain > 1.0:  # no turn could cover it that much better
            return voted
        points = self.shape_points(name)
        tried = [voted.T_base_obj]
        for axis, rot in enumerate((rot_x, rot_y, rot_z)):
            for quarter in (1, 2, 3):
                T = voted.T_base_obj @ make_transform(rot(quarter * np.pi / 2), np.zeros(3))
                if any(shape_distance(points, T, U) < s.turn_same_m for U in tried):
                    continue
                tried.append(T)
                trial = replace(voted, T_base_obj=T, explained=[], coverage=[], seen=0, reason="", turned=f"{90 * quarter}° about {'xyz'[axis]}")
                here = {**objects, name: trial}
                self._refine_one(views, here, T_base_cams, name)
                self._explain(views, here, T_base_cams, only=name)
                if (trial.fused and len(trial.explained) >= len(voted.explained) and trial.median_coverage >= voted.median_coverage + s.turn_min_gain
                        and trial.median_coverage > best.median_coverage):
                    best = trial
        return best

    def _refine_one(self, views, objects, T_base_cams, name: str) -> None:
        """Step 3 for ``name`` alone, the others fixed where they are and the cameras free around ``T_base_cams`` (their corrections dropped); in place."""
        s = self.settings
        T_obj = {name: objects[name].T_base_obj.copy()}
        for _ in range(s.rounds):
            pts = {k: p for k, p in self.view_points(views, objects, T_base_cams).items() if k[1] == name}
            if not pts:
                return
            solve_scene(pts, T_obj, [T.copy() for T in T_base_cams], T_base_cams, sorted({v for v, _ in pts}), self._sdf, s)
            objects[name].T_base_obj = T_obj[name].copy()

    def _coverage(self, view: SceneView, render, own_id: int, measured: bool = True) -> float:
        """IoU of the object's rendered pixels (those with depth where ``measured``) with the foreground blobs they touch (less every other rendered object).

        The rendered pixels are those standing as high above the table as the foreground's (``foreground_height_m``), where that is known.
        """
        own = render.mask == own_id
        if self.table_z_m is not None and self.foreground_height_m is not None:
            standing = (backproject(render.depth, view.K) @ view.T_base_cam[:3, :3].T + view.T_base_cam[:3, 3])[..., 2] > self.table_z_m + self.foreground_height_m
            own &= standing
        return silhouette_iou(own & (view.depth > 0) if measured else own, view.foreground & ~((render.mask > 0) & ~own))

    def _silhouette_fits(self, view: SceneView, render, own_id: int) -> bool:
        """Whether a shape-only object's visible rendered pixels cover what stands on the table there: IoU with the foreground blobs they touch.

        The foreground less every other rendered object is split into blobs; those the
        rendered silhouette touches are the object as the depth sees it.
        """
        return view.foreground is not None and self._coverage(view, render, own_id, measured=False) >= self.settings.silhouette_min_iou

    def _render(self, view: SceneView, names, objects, T_base_cam):
        h, w = view.depth.shape
        T_cam_base = invert(T_base_cam)
        out = self.renderer.render(view.K, (w, h), [(self.models[n], T_cam_base @ objects[n].T_base_obj) for n in names], colour=False)
        return out, {n: i + 1 for i, n in enumerate(names)}


def silhouette_iou(silhouette: np.ndarray, foreground: np.ndarray) -> float:
    """IoU of a rendered ``silhouette`` (H, W) bool with the blobs of ``foreground`` (H, W) bool that it touches (0 when it touches none)."""
    n, labels = cv2.connectedComponents(foreground.astype(np.uint8), connectivity=8)
    touched = np.unique(labels[silhouette & foreground])
    blob = np.isin(labels, touched[touched > 0])
    union = int((blob | silhouette).sum())
    return float((blob & silhouette).sum() / union) if union and blob.any() else 0.0


def solve_scene(points: Mapping[tuple[int, str], np.ndarray], T_obj: dict[str, np.ndarray], T_cam: list[np.ndarray], T_fk: Sequence[np.ndarray],
                cams: Sequence[int], sdf_of, settings: FusionSettings = FusionSettings(), *, hand_eye: bool = True) -> float:
    """The joint refinement as a factor graph (gtsam): the objects' ``T_obj`` (name → T_base_obj) and the cameras ``T_cam[v]`` for v in ``cams``; in place.

    ``points[(v, name)]`` (N, 3) are camera-frame depth points of ``name`` in view v; one
    factor per (view, object) holds their SDF residuals (σ = the Huber corner, a Huber
    M-estimator over the block) with analytic Jacobians; ``sdf_of(name)`` is the object's
    field. Camera v is ``T_fk[v] · C · D_v``, every view of ``T_cam`` (those outside ``cams``
    get C alone): C a correction every view shares (the hand-eye
    calibration's error) and D_v its own, each under its prior at the identity
    (``hand_eye=False``: D_v alone, under the hand-eye prior). Levenberg–Marquardt, at most
    ``settings.iterations`` steps. Returns the final error of the graph. Measured against a
    hand-written Levenberg–Marquardt and scipy's least_squares: docs/collection.md.
    """
    s = settings
    names = sorted({n for _, n in points})
    okey = {n: gtsam.symbol("o", i) for i, n in enumerate(names)}
    dkey = {v: gtsam.symbol("d", v) for v in cams}
    hkey = gtsam.symbol("h", 0)
    graph, values = gtsam.NonlinearFactorGraph(), gtsam.Values()
    for n in names:
        values.insert(okey[n], gtsam.Pose3(T_obj[n]))
    C0 = np.eye(4)
    if hand_eye:  # a later round starts from the cameras as corrected: their shared part from the first of them
        C0 = np.linalg.inv(T_fk[cams[0]]) @ T_cam[cams[0]]
        values.insert(hkey, gtsam.Pose3(C0))
        he = gtsam.noiseModel.Diagonal.Sigmas(np.array([s.hand_eye_sigma_rad] * 3 + [s.hand_eye_sigma_m] * 3))
        graph.add(gtsam.PriorFactorPose3(hkey, gtsam.Pose3(), he))
    sigmas = [s.view_sigma_rad] * 3 + [s.view_sigma_m] * 3 if hand_eye else [s.hand_eye_sigma_rad] * 3 + [s.hand_eye_sigma_m] * 3
    view_prior = gtsam.noiseModel.Diagonal.Sigmas(np.array(sigmas))
    for v in cams:
        values.insert(dkey[v], gtsam.Pose3(np.linalg.inv(T_fk[v] @ C0) @ T_cam[v]))
        graph.add(gtsam.PriorFactorPose3(dkey[v], gtsam.Pose3(), view_prior))
    for (v, n), p in points.items():
        noise = gtsam.noiseModel.Isotropic.Sigma(len(p), s.huber_m)
        keys = [okey[n], dkey[v]] + ([hkey] if hand_eye else [])
        graph.add(gtsam.CustomFactor(noise, keys, _sdf_factor(np.asarray(p, dtype=np.float64), sdf_of(n), np.asarray(T_fk[v], dtype=np.float64), s.huber_m)))
    params = gtsam.LevenbergMarquardtParams()
    params.setMaxIterations(s.iterations)
    # gtsam's default ceiling on the damping (1e5) is small beside JᵀJ here (Σ (∇SDF / σ)² over thousands of points, ~1e9):
    # started a centimetre off, every step it allowed was still a Gauss–Newton step, overshot, and the solver gave up where it began
    params.setlambdaUpperBound(1e12)
    result = gtsam.LevenbergMarquardtOptimizer(graph, values, params).optimize()
    C = result.atPose3(hkey).matrix() if hand_eye else np.eye(4)
    for n in names:
        T_obj[n] = result.atPose3(okey[n]).matrix()
    for v in range(len(T_cam)):  # the shared correction holds for every view, also those without points of a fused object
        T_cam[v] = T_fk[v] @ C @ (result.atPose3(dkey[v]).matrix() if v in dkey else np.eye(4))
    return float(graph.error(result))


def _sdf_factor(p: np.ndarray, sdf, T_fk: np.ndarray, huber_m: float):
    """The error function of one (view, object) factor: the SDF at the view's points (N, 3) carried into the object's frame.

    The keys are the object T_o, the view's correction D and, where present, the shared C;
    the point is x = T_fk · C · D · p in the base frame. gtsam's Pose3 perturbs on the
    right, rotation first: for T_o·exp(ξ) the point in the object's frame moves by q × ω − v,
    so ∂r/∂ω = g × q and ∂r/∂v = −g (g the SDF's gradient there); for D·exp(δ), with m the
    gradient in the camera's frame, ∂r/∂ω = p × m and ∂r/∂v = m; for C·exp(δ) the same with
    D·p for p and the gradient in C's frame.

    Each point's residual is robust on its own: the factor returns r̃ = sign(r)·√(2ρ(r)) for
    the Huber loss ρ with corner ``huber_m`` (so ½Σr̃² = Σρ(r)), its Jacobian scaled by
    dr̃/dr. (gtsam's robust noise models weigh a factor's whole block by one weight, so a view
    whose points misfit a little would pull no harder than one that misfits a lot.)
    """

    def error(factor, values, H):
        keys = factor.keys()
        To = values.atPose3(keys[0]).matrix()
        D = values.atPose3(keys[1]).matrix()
        A = T_fk @ values.atPose3(keys[2]).matrix() if len(keys) > 2 else T_fk  # base ← C's frame
        y = p @ D[:3, :3].T + D[:3, 3]
        x = y @ A[:3, :3].T + A[:3, 3]
        q = (x - To[:3, 3]) @ To[:3, :3]
        r, g = sdf.query(q)
        a = np.abs(r)
        robust = np.sqrt(2.0 * np.where(a <= huber_m, 0.5 * r * r, huber_m * (a - 0.5 * huber_m)))
        scale = np.where(a <= huber_m, 1.0, huber_m / np.maximum(robust, 1e-12))
        g = g * scale[:, None]
        if H is not None:
            nb = g @ To[:3, :3].T
            m_c = nb @ A[:3, :3]
            m_d = m_c @ D[:3, :3]
            H[0] = np.hstack([np.cross(g, q), -g])
            H[1] = np.hstack([np.cross(p, m_d), m_d])
            if len(keys) > 2:
                H[2] = np.hstack([np.cross(y, m_c), m_c])
        return np.sign(r) * robust

    return error
