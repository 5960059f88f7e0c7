"""Pose evaluation by render and compare (paper III-B.4): the gate that decides which poses the robot trusts.

The object is rendered at its estimate with the system's renderer (all
objects of the frame together, so that one's pose explains another's
occlusion). Two numbers:

- s: cosine similarity of the auto-encoder codes of the observed RoI (masked
  by the predicted segmentation, as at inference) and of the rendered RoI
  (masked by the object's visible rendered pixels), both cut at the estimate;
- e: mean |D̂ − D| over the pixels both masks share where depth is valid,
  each pixel's difference clipped at ``clip_m``.

Poses are also checked against each other: two objects cannot occupy the
same space, so when more than 10% of one accepted object's volume lies over
1 cm inside another accepted object (its SDF), the one with the lower s fails
(:func:`intersection_share`). An object hidden behind others can be
placed by a global initialization inside a neighbour, where little of it is
visible to compare and the image alone cannot tell.

The pose fails when s < s* (0.5) or e > e* (0.01 m by default; the paper's
0.03 m is a setting), or when fewer than
``min_points`` pixels of Ω_obj (the refinement's point set, which keeps only
|D − D̄| < m) remain. e is taken without the margin m on purpose: over Ω_obj
itself it could never exceed m = 2 cm, below the paper's e* = 3 cm, and
would reject nothing. Why 1 cm: over the 1,800 poses of the estimation
benchmark's 40 world frames (docs/estimation.md), the share of accepted poses
within 2 cm (precision) went from 89.7% at 3 cm to 95.3% at 1 cm, the share
of good poses accepted (recall) from 93.5% to 87.1%: most wrong poses that
passed were whole objects in the wrong place with e of 1–3 cm, while good
poses lose only where their mask bleeds onto the background behind them.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selfpose.geometry import mask_box, project
from selfpose.perception.autoencoder import Autoencoder
from selfpose.perception.codebook import encode_images
from selfpose.perception.roi import RoiCamera


@dataclass(frozen=True)
class GateSettings:
    min_similarity: float = 0.5  # s*
    max_depth_error_m: float = 0.01  # e* (the paper: 0.03 m; see docs/estimation.md for why 1 cm here)
    min_points: int = 30  # pixels of Ω_obj
    margin_m: float = 0.02  # m of Ω_obj (as the refinement)
    clip_m: float = 0.10  # per-pixel depth differences are clipped here before the mean
    depth_error_over: str = "both"  # e over predicted ∩ rendered pixels ("both") or all rendered pixels ("rendered")
    min_agreement: float = 0.0  # share of the object's visible rendered pixels whose depth agrees within margin_m (0: off)
    max_intersection: float = 0.10  # share of an object's volume deeper than ``intersection_depth_m`` inside another
    intersection_depth_m: float = 0.01
    # shape and depth vouch where colour cannot judge: an object with no segmentation class, seen alone
    # (its pixels known from depth), passes on e ≤ e* and the silhouette's IoU with those pixels (see depth_vouch)
    depth_vouch: bool = True
    vouch_min_iou: float = 0.7
    # the shape check (Verdict.shape): depth alone over the rendered pixels, whatever colour and segmentation say
    shape_min_agreement: float = 0.5  # share of the visible rendered pixels whose depth agrees within margin_m
    # where the caller knows the table (its plane in the camera's frame): a pose that sinks deeper than this into it fails
    support_tolerance_m: float = 0.01


@dataclass
class Verdict:
    """The gate's decision on one pose: accepted or not, s, e (m), points of Ω_obj, why it failed ("" if accepted), and the depth agreement.

    ``agreement`` is |Ω_obj| over the object's visible rendered pixels: the
    share of the surface the estimate shows where the camera measured that
    depth (within the margin m).
    """

    accepted: bool
    similarity: float
    depth_error_m: float
    points: int
    reason: str = ""
    agreement: float = float("nan")
    shape: bool = False  # the depth alone confirms the pose (:func:`shape_check`), whatever colour says

    @classmethod
    def failed(cls, reason: str) -> Verdict:
        return cls(False, float("nan"), float("nan"), 0, reason)

    @property
    def shape_passed(self) -> bool:
        """The pose passed the gate, or at least its shape check: a candidate for scene fusion's shape-only path."""
        return self.accepted or self.shape

    @property
    def rank(self) -> int:
        """How much a pose is to be trusted: 3 passed the gate and the shape check; 2 the shape check only (colour failed);
        1 the gate only (depth over the rendered pixels disagrees); 0 neither.

        Depth over the whole rendered object outranks colour: where an object's look differs
        from its model, colour passes wrong poses by chance (s near s*), depth does not.
        """
        return 2 * self.shape + self.accepted


def evaluate_pose(
    rgb: np.ndarray,
    depth: np.ndarray,
    K: np.ndarray,
    predicted: np.ndarray,
    T_cam_obj: np.ndarray,
    rendered_rgb: np.ndarray,
    rendered_depth: np.ndarray,
    rendered_mask: np.ndarray,
    net: Autoencoder,
    camera: RoiCamera,
    settings: GateSettings = GateSettings(),
) -> Verdict:
    """The verdict on ``T_cam_obj`` (4, 4) metres.

    ``predicted`` (H, W) bool is the object's segmentation; ``rendered_*`` the
    frame rendered at the estimates (rgb (H, W, 3) uint8, depth (H, W) metres,
    and this object's visible pixels (H, W) bool).
    """
    h, w = depth.shape
    t = np.asarray(T_cam_obj, dtype=np.float64)[:3, 3]
    if t[2] <= 0.05:
        return Verdict.failed("the pose is behind or at the camera")
    u, v = project(K, t[None])[0]
    if not (0 <= u < w and 0 <= v < h):
        return Verdict.failed("the pose's centre is outside the image")
    box = mask_box(rendered_mask)  # every depth term below lies within the rendered object: the same pixels, a fraction of the frame
    d, rd, rm = depth[box], rendered_depth[box], rendered_mask[box]
    if not rm.any():
        return Verdict.failed("the object at this pose is not visible (hidden or out of view)")
    both = predicted[box] & rm & (d > 0) & (rd > 0)
    diff = np.abs(d - rd)
    points = int((both & (diff < settings.margin_m)).sum())
    agreement = points / int(rm.sum())
    over = both if settings.depth_error_over == "both" else rm & (d > 0) & (rd > 0)
    error = float(np.minimum(diff[over], settings.clip_m).mean()) if over.any() else float("nan")
    observed, rendered = camera.crops(K, u, v, t[2], (rgb, predicted), (rendered_rgb, rendered_mask))
    shape = shape_check(d, rd, rm, settings)
    if not observed.any():
        return Verdict(False, float("nan"), error, points, "the observed RoI is empty (nothing segmented there)", agreement, shape)
    codes = encode_images(net, np.stack([observed, rendered]))
    s = float(codes[0] @ codes[1])
    if points < settings.min_points:
        return Verdict(False, s, error, points, f"too few points ({points} < {settings.min_points})", agreement, shape)
    if s < settings.min_similarity:
        return Verdict(False, s, error, points, f"similarity {s:.2f} < {settings.min_similarity:g}", agreement, shape)
    if not error <= settings.max_depth_error_m:
        return Verdict(False, s, error, points, f"depth error {error * 1000:.0f} mm > {settings.max_depth_error_m * 1000:.0f} mm", agreement, shape)
    if agreement < settings.min_agreement:
        return Verdict(False, s, error, points, f"depth agrees on {agreement:.0%} of the object < {settings.min_agreement:.0%}", agreement, shape)
    return Verdict(True, s, error, points, agreement=agreement, shape=shape)


def shape_check(depth: np.ndarray, rendered_depth: np.ndarray, rendered_mask: np.ndarray, settings: GateSettings = GateSettings()) -> bool:
    """Whether depth alone confirms a pose: over its visible rendered pixels ``rendered_mask`` (H, W) bool, not the segmentation.

    An object whose look differs from its model (a product update) fails colour at every
    pose and may be segmented as something else or not at all, so this check asks only the
    depth, over the visible rendered pixels where the camera measured depth (holes, a metal
    lid's, count neither way): at least ``min_points`` of them agree within ``margin_m``,
    they are at least ``shape_min_agreement`` of those pixels, and the mean clipped |D − D̂|
    over them is at most e*. One frame cannot tell a right pose from a wrong one that fits
    its depth; scene fusion decides on such candidates across views.
    """
    measured = rendered_mask & (depth > 0)
    error, share = depth_agreement(depth, rendered_depth, measured, settings.margin_m, settings.clip_m)
    points = share * int(measured.sum())
    return bool(points >= settings.min_points and share >= max(settings.shape_min_agreement, settings.min_agreement) and error <= settings.max_depth_error_m)


def depth_agreement(depth: np.ndarray, rendered_depth: np.ndarray, pixels: np.ndarray, margin_m: float, clip_m: float = 0.10) -> tuple[float, float]:
    """How well a rendering explains the measured depth over ``pixels`` (H, W) bool: (e m, share).

    e is the mean |D − D̂| over the pixels where both depths are valid (each
    difference clipped at ``clip_m``; NaN where none is); share is the part of all
    ``pixels`` whose measured depth agrees within ``margin_m`` (missing depth does not agree).
    """
    both = pixels & (depth > 0) & (rendered_depth > 0)
    diff = np.abs(depth - rendered_depth)[both]
    n = int(pixels.sum())
    error = float(np.minimum(diff, clip_m).mean()) if len(diff) else float("nan")
    return error, (float((diff < margin_m).sum()) / n if n else 0.0)


def depth_vouch(verdict: Verdict, rendered_mask: np.ndarray, known_pixels: np.ndarray, settings: GateSettings = GateSettings()) -> Verdict:
    """The gate for an object whose appearance the auto-encoder cannot judge: shape and depth decide.

    Such an object has no segmentation class, so its pixels come from elsewhere
    (``known_pixels`` (H, W) bool: everything above the table in a single-object scene)
    and its colour similarity s says little either way (measured: 0.51–0.58 for right
    and wrong poses of the product-updated power drill alike). So the rendered
    silhouette ``rendered_mask`` (H, W) bool must cover the known pixels with IoU ≥
    ``vouch_min_iou``, whatever s says: a pose that passed without that is rejected, one
    that failed only on colour but passes depth (e ≤ e*, enough points) and the IoU is
    accepted ("vouched: ..."). A pose that failed for any other reason keeps its verdict.
    """
    v = verdict
    colour_only = (not v.accepted and v.reason.startswith("similarity") and v.depth_error_m <= settings.max_depth_error_m and v.points >= settings.min_points
                   and not v.agreement < settings.min_agreement)
    if not (v.accepted or colour_only):
        return v
    union = int((rendered_mask | known_pixels).sum())
    iou = float((rendered_mask & known_pixels).sum() / union) if union else 0.0
    if iou < settings.vouch_min_iou:
        return Verdict(False, v.similarity, v.depth_error_m, v.points, f"silhouette IoU {iou:.2f} < {settings.vouch_min_iou:g} with the pixels on the table", v.agreement)
    if v.accepted:
        return v
    return Verdict(True, v.similarity, v.depth_error_m, v.points, f"vouched: depth {v.depth_error_m * 1000:.1f} mm, silhouette IoU {iou:.2f} (colour s {v.similarity:.2f})", v.agreement, v.shape)


def support_depth(interior: np.ndarray, T_cam_obj: np.ndarray, plane: np.ndarray) -> float:
    """How deep (m, ≥ 0) the object sinks below a supporting plane: the lowest of its ``interior`` points (N, 3), object frame.

    ``plane`` (4,) is (n, d) in the camera's frame with n a unit normal pointing up from
    the table: a point x is above it where n · x + d ≥ 0. An object on the table sinks by
    0 (give or take its pose's error); a pose that hides a box inside the table top, where
    the rendered top face coincides with the measured table, sinks by its height.
    """
    T = np.asarray(T_cam_obj, dtype=np.float64)
    x = np.asarray(interior, dtype=np.float64) @ T[:3, :3].T + T[:3, 3]
    return float(max(0.0, -(x @ plane[:3] + plane[3]).min())) if len(x) else 0.0


def table_plane(T_base_cam: np.ndarray, table_z_m: float) -> np.ndarray:
    """The table top z = ``table_z_m`` of the base frame as a plane (n, d) (4,) in the camera's frame (``T_base_cam`` (4, 4))."""
    T = np.asarray(T_base_cam, dtype=np.float64)
    return np.append(T[2, :3], T[2, 3] - table_z_m)


def interior_points(sdf, max_points: int = 2000) -> np.ndarray:
    """Points (N, 3) metres in the object's frame filling its inside: the SDF grid's voxel centres with negative distance.

    Evenly subsampled to at most ``max_points``.
    """
    idx = np.argwhere(sdf.values < 0)
    if len(idx) > max_points:
        idx = idx[np.linspace(0, len(idx) - 1, max_points).astype(np.int64)]
    return sdf.origin + idx * sdf.voxel


def intersection_share(interior_a: np.ndarray, T_cam_a: np.ndarray, sdf_b, T_cam_b: np.ndarray, depth_m: float) -> float:
    """Share of object a's volume lying deeper than ``depth_m`` inside object b.

    ``interior_a`` (N, 3) are points filling a (its frame, metres; :func:`interior_points`),
    ``sdf_b`` is b's :class:`~selfpose.estimation.sdf.SignedDistanceField`; poses are ``T_cam_obj`` (4, 4).
    Objects that touch, with poses a few millimetres off, share nothing this deep.
    """
    T_b_a = np.linalg.inv(np.asarray(T_cam_b, dtype=np.float64)) @ np.asarray(T_cam_a, dtype=np.float64)
    p = np.asarray(interior_a, dtype=np.float64) @ T_b_a[:3, :3].T + T_b_a[:3, 3]
    return float(np.mean(sdf_b.distance(p) < -depth_m)) if len(p) else 0.0
