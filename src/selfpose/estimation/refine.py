"""6D pose refinement with the object's signed distance field (paper III-B.3).

The points are the depth pixels of the object that the estimate explains:
Ω_obj = Ω̂ (predicted mask) ∩ Ω̄ (mask of the object rendered at the estimate)
∩ {|D − D̄| < m}, back-projected with K. Refinement minimises

    E(R, t) = Σ_i ρ(SDF(Rᵀ (p_i − t))) + λ/2 ‖t − t̄‖²

over the pose, with the paper's λ = 0.001 and t̄ the initial translation. The
paper's ρ is |·|; here it is the Huber function with a 2 mm corner: |·| for
the large residuals (robust to the points that are not the object), smooth
near 0 so that Gauss–Newton converges. The optimiser is Levenberg–Marquardt
on iteratively reweighted least squares with the pose updated on SE(3)
(a left perturbation exp(δ)·T), the SDF's trilinear gradient in the
Jacobian; a step is taken only if it lowers E, so E never rises.

Before it, the pose is moved along its viewing ray by the median of D − D̄
over Ω̂ ∩ Ω̄ (differences under 10 cm; ``align_depth``): from RGB alone the
filter's depth comes from the RoI's scale and is often centimetres off, and
with m = 2 cm Ω_obj would then hold few or none of the object's points.

Jacobian of r_i = SDF(q_i), q_i = Rᵀ(p_i − t) for T ← exp((ω, v))·T: with
n_i = R ∇SDF(q_i) (the gradient in the camera frame),
∂r_i/∂ω = (n_i × p_i)ᵀ and ∂r_i/∂v = −n_iᵀ.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from selfpose.estimation.sdf import SignedDistanceField
from selfpose.geometry import make_transform, mask_box
from selfpose.rotations import rotvec_to_matrix


@dataclass(frozen=True)
class RefineSettings:
    margin_m: float = 0.02  # m: |D − D̄| < m keeps a point in Ω_obj
    weight: float = 0.001  # λ of the translation prior
    huber_m: float = 0.002  # corner of the robust loss
    iterations: int = 30
    min_points: int = 30  # fewer points: no refinement (a failed verdict upstream)
    max_points: int = 3000  # subsampled beyond this (the cost is per point)
    tolerance: float = 1e-6  # stop when a step changes the pose by less (rad + m)
    rounds: int = 2  # re-select Ω_obj around the refined pose this many times in all
    align_depth: bool = True  # first move the pose along its ray so the rendered depth meets the observed (median)
    align_range_m: float = 0.10  # depth differences considered by that alignment


@dataclass
class RefineResult:
    """The refined pose ``T_cam_obj`` (4, 4) metres, the points used, the final mean |SDF| (m) and iterations run."""

    T_cam_obj: np.ndarray
    points: int
    residual_m: float
    iterations: int
    converged: bool


def object_points(depth: np.ndarray, K: np.ndarray, predicted: np.ndarray, rendered_mask: np.ndarray, rendered_depth: np.ndarray, margin_m: float) -> np.ndarray:
    """Camera-frame points (N, 3) metres of Ω_obj = predicted ∩ rendered ∩ {|D − D̄| < m}, valid depth only (in the image's row-major order)."""
    rows, cols = box = mask_box(rendered_mask)  # Ω lies within the rendered object
    d, rd = depth[box], rendered_depth[box]
    omega = predicted[box] & rendered_mask[box] & (d > 0) & (rd > 0) & (np.abs(d - rd) < margin_m)
    v, u = np.nonzero(omega)
    z = d[v, u].astype(np.float64)
    v, u = v + rows.start, u + cols.start
    K = np.asarray(K, dtype=np.float64)
    return np.column_stack([(u - K[0, 2]) / K[0, 0] * z, (v - K[1, 2]) / K[1, 1] * z, z])


def align_depth(T_cam_obj: np.ndarray, depth: np.ndarray, predicted: np.ndarray, rendered_mask: np.ndarray, rendered_depth: np.ndarray, max_m: float) -> tuple[np.ndarray, float]:
    """The pose moved along its ray by median(D − D̄) over predicted ∩ rendered (|D − D̄| < ``max_m``), and the depth ratio applied.

    Returns (T (4, 4), ratio): the translation is scaled by ``ratio`` = (z + Δ) / z; the
    rendered depth scales by about the same. Unchanged (ratio 1) where nothing overlaps.
    """
    box = mask_box(rendered_mask)  # the overlap lies within the rendered object
    d, rd = depth[box], rendered_depth[box]
    both = predicted[box] & rendered_mask[box] & (d > 0) & (rd > 0)
    diff = (d - rd)[both]
    diff = diff[np.abs(diff) < max_m]
    T = np.asarray(T_cam_obj, dtype=np.float64).copy()
    if len(diff) < 10 or T[2, 3] <= 0:
        return T, 1.0
    ratio = float((T[2, 3] + np.median(diff)) / T[2, 3])
    T[:3, 3] *= ratio
    return T, ratio


def refine_pose(sdf: SignedDistanceField, depth: np.ndarray, K: np.ndarray, predicted: np.ndarray, T_cam_obj: np.ndarray, rendered_mask: np.ndarray, rendered_depth: np.ndarray, settings: RefineSettings = RefineSettings()) -> RefineResult:
    """One round of refinement from a rendering of the current pose: depth alignment, Ω_obj, Levenberg–Marquardt.

    ``predicted`` (H, W) bool is the object's segmentation; ``rendered_mask`` (H, W) bool and
    ``rendered_depth`` (H, W) metres the object's visible pixels and depth rendered at ``T_cam_obj``.
    """
    T, ratio = T_cam_obj, 1.0
    if settings.align_depth:
        T, ratio = align_depth(T_cam_obj, depth, predicted, rendered_mask, rendered_depth, settings.align_range_m)
    pts = object_points(depth, K, predicted, rendered_mask, rendered_depth * ratio, settings.margin_m)
    return refine_points(sdf, pts, T, settings)


def huber_weights(r: np.ndarray, c: float) -> np.ndarray:
    """Iteratively-reweighted least squares weights of the Huber loss with corner ``c`` for residuals ``r``."""
    a = np.abs(r)
    return np.where(a <= c, 1.0, c / np.maximum(a, 1e-12))


def huber(r: np.ndarray, c: float) -> np.ndarray:
    """The Huber loss of residuals ``r``: r²/2 within ``c``, linear beyond."""
    a = np.abs(r)
    return np.where(a <= c, 0.5 * r * r, c * (a - 0.5 * c))


def damped_steps(H: np.ndarray, b: np.ndarray, mu: float, tries: int = 8):
    """Levenberg–Marquardt's trial steps δ = −(H + μ·diag(H))⁻¹ b for μ, 10μ, 100μ, …: yields (δ, μ); take the first that lowers the energy."""
    for _ in range(tries):
        try:
            yield -np.linalg.solve(H + mu * np.diag(np.diag(H) + 1e-9), b), mu
        except np.linalg.LinAlgError:
            pass
        mu *= 10


def refine_points(sdf: SignedDistanceField, points: np.ndarray, T_init: np.ndarray, settings: RefineSettings = RefineSettings(), t_prior: np.ndarray | None = None) -> RefineResult:
    """Levenberg–Marquardt on E(R, t) for camera-frame points (N, 3) from ``T_init`` (4, 4).

    ``t_prior`` is t̄ (default: the initial translation). With fewer than
    ``settings.min_points`` points the initial pose comes back unchanged
    (``converged=False``, 0 iterations).
    """
    T = np.asarray(T_init, dtype=np.float64).copy()
    p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
    t_bar = T[:3, 3].copy() if t_prior is None else np.asarray(t_prior, dtype=np.float64)
    if len(p) < settings.min_points:
        return RefineResult(T, len(p), float("nan"), 0, False)
    if len(p) > settings.max_points:
        p = p[np.linspace(0, len(p) - 1, settings.max_points).astype(np.int64)]
    lam, c = settings.weight, settings.huber_m

    def energy(T: np.ndarray) -> tuple[float, np.ndarray, np.ndarray]:
        q = (p - T[:3, 3]) @ T[:3, :3]
        r, g = sdf.query(q)
        dt = T[:3, 3] - t_bar
        return float(huber(r, c).sum() + 0.5 * lam * dt @ dt), r, g

    E, r, g = energy(T)
    mu = 1e-3
    converged = False
    it = 0
    J = np.empty((len(p), 6))  # (N, 6): ∂r/∂(ω, v) = (n × p, −n), filled in place each iteration
    while it < settings.iterations:
        it += 1
        n = g @ T[:3, :3].T  # gradients in the camera frame
        J[:, 0] = n[:, 1] * p[:, 2] - n[:, 2] * p[:, 1]  # n × p, term by term as np.cross computes it
        J[:, 1] = n[:, 2] * p[:, 0] - n[:, 0] * p[:, 2]
        J[:, 2] = n[:, 0] * p[:, 1] - n[:, 1] * p[:, 0]
        np.negative(n, out=J[:, 3:])
        w = huber_weights(r, c)
        H = J.T @ (J * w[:, None])
        b = J.T @ (w * r)
        # translation prior: t' ≈ t + v + ω × t, so ∂t/∂(ω, v) = [−[t]×, I]
        t = T[:3, 3]
        Jt = np.hstack([-_skew(t), np.eye(3)])
        H += lam * Jt.T @ Jt
        b += lam * Jt.T @ (t - t_bar)
        step_taken = False
        for delta, mu_tried in damped_steps(H, b, mu):
            T_new = apply_twist(delta, T)
            E_new, r_new, g_new = energy(T_new)
            if E_new < E:
                T, E, r, g = T_new, E_new, r_new, g_new
                mu = max(mu_tried / 3, 1e-7)
                step_taken = True
                break
        if not step_taken or np.abs(delta).sum() < settings.tolerance:
            converged = True
            break
    return RefineResult(T, len(p), float(np.mean(np.abs(r))), it, converged)


def _skew(t: np.ndarray) -> np.ndarray:
    x, y, z = t
    return np.array([[0.0, -z, y], [z, 0.0, -x], [-y, x, 0.0]])


def apply_twist(delta: np.ndarray, T: np.ndarray) -> np.ndarray:
    """exp(δ)·T for δ = (ω, v): rotate the pose about the camera origin by ω, then translate by v (first order in v)."""
    R = rotvec_to_matrix(delta[:3])
    return make_transform(R @ T[:3, :3], R @ T[:3, 3] + delta[3:])
