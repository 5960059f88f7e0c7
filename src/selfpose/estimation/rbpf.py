"""PoseRBPF: a Rao-Blackwellized particle filter over an object's 6D pose (paper III-B.1, Deng et al. RSS 2019).

Each particle is a translation (u, v, z) — the object centre's pixel and its
camera-frame depth — carrying a full distribution over the codebook's rotation
grid (an array of ``grid.size``). One filter step on an image:

1. cut every particle's RoI with the auto-encoder's RoI camera (masked by the
   object's segmentation, as the auto-encoders were trained), encode them all
   (``ENCODE_CHUNK`` at a time; in bfloat16 on a CPU that has it natively,
   ``encoder_precision``: 3.6× faster for 150 RoIs on the development machine,
   codes within 0.003 of float32's, the held-out scores the same);
2. cosine similarities of the codes with the whole codebook, divided by their
   maximum and passed through a Gaussian centred at 1 (width σ, PoseRBPF's
   configs use about 0.05), give a likelihood per (particle, rotation);
3. per particle: posterior over rotations = likelihood × prior; the particle's
   weight is its sum, as in PoseRBPF (``particle_weight="sum"``: the
   translation's likelihood marginalised over rotation), or its largest entry
   (``"max"``). Measured on clean rendered cracker_box frames (32-px RoIs,
   a 15° grid, 120 particles, 8 runs): with an auto-encoder trained 400 steps
   the sum found the rotation within 5° in 8 of 8 runs, the largest entry in
   6; with a collapsed one (150 steps, every code alike) the sum preferred
   ambiguous RoIs off the object (a RoI 20 px off matched many rotations
   moderately: mean likelihood 0.015 against 0.008 centred) and both failed;
4. optionally (RGB-D) the depth of each particle's best rotations, taken from
   a depth codebook, is compared with the observed depth in its RoI, and
   multiplies their likelihood (see :mod:`selfpose.perception.depth_codebook`);
5. resample (systematic), jitter translations, smooth rotation distributions.

The estimate is the weighted mean translation and the mode of the weighted
mixture of rotation distributions, refined to the weighted mean of the
rotations around the mode: the mode is symmetry-safe (equivalent rotations of
a symmetric object are separate peaks; the mean over all of them would be
none of them), the local mean gives sub-bin accuracy.

Tensors: rotation distributions live in torch (``(N, grid.size)`` float32),
everything else in numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
import torch

from selfpose.estimation.grid_shift import grid_shift
from selfpose.perception.autoencoder import Autoencoder
from selfpose.perception.codebook import Codebook, encode_tensor
from selfpose.perception.depth_codebook import DepthCodebook
from selfpose.perception.roi import RoiCamera, pose_from_roi, ray_rotation, roi_rotation, roi_tensor
from selfpose.precision import autocast, resolve
from selfpose.rotations import matrix_to_quaternion, quaternion_to_matrix, rotation_angle

# RoIs per encoder call: a global step's 900 RoIs in one call took 0.50 s, in chunks of 150 0.35 s with the same
# codes (64-px RoIs, Intel Xeon, 2 cores): the activations of smaller batches stay in the caches
ENCODE_CHUNK = 150


# particles per pass of a step after the similarities: 16 × 23,328 cells × 4 bytes (1.5 MB) stay in a core's L2 cache
# through the likelihood, the prior, the depth and the normalization, where whole-tensor passes went to memory each time
STEP_CHUNK = 16

LIKELIHOOD_EXPONENT_FLOOR = -87.0  # the likelihood's exponent is floored here (see PoseRBPF._likelihood)


@dataclass(frozen=True)
class FilterSettings:
    """PoseRBPF settings (paper and PoseRBPF defaults where they give one)."""

    particles: int = 300  # PoseRBPF's configs: 300 to initialize
    steps: int = 3  # filter steps on the same image (K)
    sigma_uv_px: float = 20.0  # initial (u, v) ~ N(detected centre, σ)
    depth_range_m: float = 0.1  # initial z ~ U(D(u, v) ± d/2)
    likelihood_width: float = 0.05  # σ of the Gaussian on 1 − s/s_max
    particle_weight: str = "sum"  # "sum": marginalised over rotations (PoseRBPF); "max": the best rotation's (see the module docstring)
    uv_noise_px: float = 3.0  # jitter of (u, v) after resampling, between steps on one image
    z_noise_m: float = 0.008  # jitter of z after resampling
    rotation_blur_passes: int = 1  # [1, 2, 1]/4 blurs of the rotation distributions between steps (σ = √(passes/2) cells)
    use_depth: bool = False  # RGB-D: the depth of each particle's best rotations enters its likelihood
    depth_sigma_m: float = 0.01  # width of the depth likelihood (mean |Δ depth|)
    depth_clip_m: float = 0.04  # per-pixel depth differences are clipped at this (occluders, holes)
    depth_top_k: int = 8  # rotations per particle whose depth is compared
    encoder_precision: str = "auto"  # the particles' RoI encodings: "auto" bfloat16 autocast where the CPU has it natively, else float32 (selfpose.precision)
    prior_floor: float = 1e-9  # the likelihood is computed only on grid cells whose prior reaches this share of the largest (0: every cell)
    global_particles: int = 900  # global initialization: particles spread over the image
    global_steps: int = 6
    seed: int = 0


@dataclass
class FilterEstimate:
    """What the filter believes after its steps.

    ``T_cam_obj`` (4, 4) metres; ``uvz`` the mean translation particle; ``score``
    the best cosine similarity seen in the last step; ``spread_px`` the weighted
    std of the particles' (u, v).
    """

    T_cam_obj: np.ndarray
    uvz: np.ndarray
    score: float
    spread_px: float


class PoseRBPF:
    """The particle filter of one object. Create, :meth:`init_around` or :meth:`init_global`, then :meth:`step`."""

    def __init__(
        self,
        net: Autoencoder,
        codebook: Codebook,
        camera: RoiCamera,
        settings: FilterSettings = FilterSettings(),
        depth_codebook: DepthCodebook | None = None,
        diameter: float | None = None,
    ):
        if settings.use_depth and depth_codebook is None:
            raise ValueError("the RGB-D filter needs a depth codebook")
        self.net = net
        self._bf16 = resolve(settings.encoder_precision) == "bf16"
        self.codebook = codebook
        self.camera = camera
        self.settings = settings
        self.depth_codebook = depth_codebook
        self.diameter = float(diameter) if diameter is not None else camera.side_m / 1.2
        self.grid = codebook.grid
        self.rng = np.random.default_rng(settings.seed)
        self._codes = torch.from_numpy(np.ascontiguousarray(codebook.codes, dtype=np.float32))
        self.uvz = np.zeros((0, 3))
        self.rotations = torch.zeros(0, self.grid.size)
        self.weights = np.zeros(0)
        self.last_score = 0.0
        self._copies: np.ndarray | None = None  # after resampling: each particle's parent index (particles of one parent share their distribution)

    # -- initial particles ------------------------------------------------------------------------

    def init_around(self, centre_uv: tuple[float, float], depth: np.ndarray, fallback_z: float, n: int | None = None) -> None:
        """Particles around a detected centre: (u, v) ~ N(centre, σ_uv), z ~ U(D(u, v) ± d/2).

        ``depth`` (H, W) metres (0 = no measurement); where D(u, v) is missing
        ``fallback_z`` (e.g. the detection's predicted centre depth) stands in.
        """
        s = self.settings
        n = n or s.particles
        uv = np.asarray(centre_uv, dtype=np.float64)[None] + self.rng.normal(0.0, s.sigma_uv_px, (n, 2))
        base = _depth_at(depth, uv, fallback_z)
        z = base + self.rng.uniform(-s.depth_range_m / 2, s.depth_range_m / 2, n)
        self._reset(np.column_stack([uv, np.maximum(z, 0.05)]))

    def init_global(self, depth: np.ndarray, candidates: np.ndarray | None = None, n: int | None = None) -> None:
        """Particles spread over the image where depth is valid (or over ``candidates`` (H, W) bool pixels).

        For an object the segmentation did not find: the paper's curriculum relies on it.
        """
        s = self.settings
        n = n or s.global_particles
        ok = depth > 0 if candidates is None else (candidates & (depth > 0))
        vs, us = np.nonzero(ok)
        if len(us) == 0:
            raise ValueError("no pixel with valid depth to place particles on")
        pick = self.rng.integers(0, len(us), n)
        uv = np.column_stack([us[pick], vs[pick]]).astype(np.float64) + self.rng.uniform(-0.5, 0.5, (n, 2))
        # the centre lies behind the visible surface, by up to the object's radius
        z = depth[vs[pick], us[pick]] + self.rng.uniform(0.0, self.diameter / 2, n)
        self._reset(np.column_stack([uv, z]))

    def init_at(self, T_cam_obj: np.ndarray, K: np.ndarray, n: int | None = None, spread_px: float = 4.0,
                spread_m: float = 0.01, rotation_sigma_rad: float | None = None) -> None:
        """Particles around a known pose ``T_cam_obj`` (4, 4): (u, v) ~ N(its pixel, spread), z ~ N(its depth, spread).

        Every particle's rotation distribution is a Gaussian in angle around the pose's
        RoI rotation (σ = one grid step unless given), so sub-cell accuracy is kept. How a
        track starts from a verified initialization.
        """
        n = n or self.settings.particles
        K = np.asarray(K, dtype=np.float64)
        t = np.asarray(T_cam_obj, dtype=np.float64)[:3, 3]
        u, v = (K @ t)[:2] / t[2]
        uv = np.array([u, v])[None] + self.rng.normal(0.0, spread_px, (n, 2))
        z = np.maximum(t[2] + self.rng.normal(0.0, spread_m, n), 0.05)
        self._reset(np.column_stack([uv, z]))
        self.rotations = self._rotation_prior(K, u, v, T_cam_obj, rotation_sigma_rad).expand(n, -1).clone()
        self._copies = np.zeros(n, dtype=np.int64)  # one distribution for all

    def _rotation_prior(self, K: np.ndarray, u: float, v: float, T_cam_obj: np.ndarray, sigma_rad: float | None) -> torch.Tensor:
        """A distribution (grid.size,) over the grid: a Gaussian in angle (σ = one grid step unless given) around the
        RoI rotation of ``T_cam_obj`` seen at pixel (u, v)."""
        R_roi = roi_rotation(K, u, v, np.asarray(T_cam_obj)[:3, :3])
        angle = rotation_angle(self.grid.all_rotations, R_roi[None])
        dist = torch.from_numpy(np.exp(-0.5 * (angle / (sigma_rad or self.grid.step)) ** 2).astype(np.float32))
        return dist / dist.sum()

    def probe(self, T_cam_obj: np.ndarray, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None,
              rotation_sigma_rad: float | None = None) -> FilterEstimate:
        """What a filter started at ``T_cam_obj`` (4, 4) would say of its rotation on this image; this filter is left as it was.

        One particle at the pose's centre pixel and depth, its rotation distribution the Gaussian around the
        pose that :meth:`init_at` gives (σ ``rotation_sigma_rad``), one update on the image: one RoI encoded
        instead of a step's ``particles``, the same likelihood (and depth factor, RGB-D). The estimate's rotation
        is the mode of that particle's posterior, refined locally as :meth:`estimate` does.
        """
        K = np.asarray(K, dtype=np.float64)
        t = np.asarray(T_cam_obj, dtype=np.float64)[:3, 3]
        u, v = (K @ t)[:2] / t[2]
        state = (self.uvz, self.rotations, self.weights, self._copies, self.last_score)
        try:
            self.uvz = np.array([[u, v, max(float(t[2]), 0.05)]])
            self.rotations = self._rotation_prior(K, u, v, T_cam_obj, rotation_sigma_rad)[None].clone()
            self.weights, self._copies = np.ones(1), None
            self._update(rgb, depth, K, mask)
            return self.estimate(K)
        finally:
            self.uvz, self.rotations, self.weights, self._copies, self.last_score = state

    def move(self, T_new_old: np.ndarray, K: np.ndarray, translation_noise_m: float, rotation_noise_rad: float) -> None:
        """Motion update for a camera that moved by ``T_new_old`` (4, 4) (old camera frame → new one, from forward kinematics).

        Translations: t' = ΔR t + Δt + N(0, Σt) per particle, re-projected to (u, v, z).
        Rotations: every distribution shifted by the RoI rotation the move causes at the
        mean particle (ΔR seen through the rays of the old and the new centre pixel), by
        trilinear resampling of the grid (:mod:`selfpose.estimation.grid_shift`), then
        blurred by ΣR (``rotation_noise_rad``).
        """
        if len(self.uvz) == 0:
            raise RuntimeError("initialize the particles first")
        K = np.asarray(K, dtype=np.float64)
        dR, dt = np.asarray(T_new_old)[:3, :3], np.asarray(T_new_old)[:3, 3]
        rays = np.linalg.solve(K, np.column_stack([self.uvz[:, :2], np.ones(len(self.uvz))]).T).T
        t_old = rays * self.uvz[:, 2:3]
        mean_old = (self.weights[:, None] * t_old).sum(0)
        mean_new = dR @ mean_old + dt
        u0, v0 = (K @ mean_old)[:2] / mean_old[2]
        u1, v1 = (K @ mean_new)[:2] / mean_new[2]
        delta_roi = ray_rotation(K, u1, v1).T @ dR @ ray_rotation(K, u0, v0)
        passes, side = blur_for_sigma(rotation_noise_rad, self.grid.step)
        shift = grid_shift(self.grid, delta_roi)
        if self._copies is not None:
            parents, first, rows = np.unique(self._copies, return_index=True, return_inverse=True)
            moved = smooth_rotations(shift.apply(self.rotations[torch.from_numpy(first)]), self.grid.shape, passes, side)
            self.rotations = moved[torch.from_numpy(rows)]  # the copies still share their (moved) distribution
        else:
            self.rotations = smooth_rotations(shift.apply(self.rotations), self.grid.shape, passes, side)
        t_new = t_old @ dR.T + dt + self.rng.normal(0.0, translation_noise_m, t_old.shape)
        z = np.maximum(t_new[:, 2], 0.05)
        uv = (t_new @ K.T)[:, :2] / z[:, None]
        self.uvz = np.column_stack([uv, z])

    def translate(self, offset_cam: np.ndarray, K: np.ndarray) -> None:
        """Shift every particle by ``offset_cam`` (3,) metres in the camera frame (a refined pose's correction)."""
        K = np.asarray(K, dtype=np.float64)
        rays = np.linalg.solve(K, np.column_stack([self.uvz[:, :2], np.ones(len(self.uvz))]).T).T
        t = rays * self.uvz[:, 2:3] + np.asarray(offset_cam, dtype=np.float64)
        z = np.maximum(t[:, 2], 0.05)
        self.uvz = np.column_stack([(t @ K.T)[:, :2] / z[:, None], z])

    def _reset(self, uvz: np.ndarray) -> None:
        self._copies = None
        self.uvz = uvz
        self.rotations = torch.full((len(uvz), self.grid.size), 1.0 / self.grid.size)
        self.weights = np.full(len(uvz), 1.0 / len(uvz))

    # -- one step ----------------------------------------------------------------------------------

    def step(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None, resample: bool = True) -> FilterEstimate:
        """One filter update on an image; returns the estimate (before resampling).

        ``mask`` (H, W) bool is the object's segmentation (None: the RoIs are
        masked by depth around each particle's z instead, for global search
        when segmentation found nothing).
        """
        self._update(rgb, depth, K, mask)
        estimate = self.estimate(K)
        if resample:
            self._resample()
        return estimate

    def run(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None, steps: int | None = None) -> FilterEstimate:
        """K steps on the same image (the last one without resampling, so the estimate keeps every particle).

        Only the last step's estimate is made: an estimate changes nothing in the filter.
        """
        steps = steps or self.settings.steps
        for i in range(steps):
            self._update(rgb, depth, K, mask)
            if i + 1 < steps:
                self._resample()
        return self.estimate(K)

    @torch.no_grad()
    def _update(self, rgb: np.ndarray, depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None) -> None:
        """The weights and rotation posteriors of every particle on an image (a step before its estimate and resampling).

        Everything after the similarities is per particle, so it runs ``STEP_CHUNK``
        particles at a time, each pass over a chunk in the caches (the posterior is
        written into the similarities' memory); the same numbers as whole-tensor passes.
        """
        if len(self.uvz) == 0:
            raise RuntimeError("initialize the particles first (init_around or init_global)")
        rois, masks, roi_depth = self._rois(rgb, depth, K, mask)
        codes = self._encode(rois)
        sim = codes @ self._codes.T  # (N, G) cosine similarities
        self.last_score = float(sim.max())
        empty = torch.from_numpy(masks.reshape(len(masks), -1).sum(1) < 0.02 * masks[0].size)
        cells = self._cells_with_mass()  # None: every cell; else the prior is (numerically) zero elsewhere, so is the posterior
        depth_terms = self._depth_terms(depth, K, mask, masks, roi_depth) if self.settings.use_depth else None
        by_max = self.settings.particle_weight == "max"
        w = torch.empty(len(sim))
        for start in range(0, len(sim), STEP_CHUNK):
            rows = slice(start, start + STEP_CHUNK)
            prior, post = self.rotations[rows], sim[rows]
            if cells is None:
                lik = self._likelihood(post, self.last_score)  # in place
                lik[empty[rows]] = 1e-6  # a RoI with (almost) nothing of the object in it explains nothing
                lik.mul_(prior)
            else:
                lik = self._likelihood(post[:, cells], self.last_score)
                lik[empty[rows]] = 1e-6
                post.zero_()[:, cells] = lik.mul_(prior[:, cells])
            if depth_terms is not None:
                self._depth_factor(post, rows, depth_terms)
            total = post.sum(1)
            w[rows] = post.max(1).values / prior.max(1).values.clamp_min(1e-30) if by_max else total
            post /= total.clamp_min(1e-30)[:, None]
        weights = self.weights * w.double().numpy()
        total = weights.sum()
        self.weights = weights / total if total > 0 and np.isfinite(total) else np.full(len(weights), 1.0 / len(weights))
        self.rotations = sim
        self._copies = None

    def _rois(self, rgb, depth, K, mask) -> tuple[np.ndarray, np.ndarray, np.ndarray | None]:
        """RGB RoIs (N, S, S, 3) uint8 as the auto-encoder takes them, their masks (N, S, S) bool and, where the
        masks came from depth (no segmentation), the depth RoIs (N, S, S) (else None)."""
        cam = self.camera
        d = None
        if mask is not None:
            m = cam.crop_many(mask.astype(np.uint8), K, self.uvz, nearest=True) > 0
        else:
            # no segmentation: keep what lies within the object's radius of each particle's depth
            d = cam.crop_many(depth, K, self.uvz, nearest=True)
            m = np.empty(d.shape, bool)
            for start in range(0, len(d), STEP_CHUNK):  # in chunks: the float64 differences stay in the caches
                rows = slice(start, start + STEP_CHUNK)
                np.logical_and(d[rows] > 0, np.abs(d[rows] - self.uvz[rows, 2, None, None]) < 0.6 * self.diameter, out=m[rows])
        rois = cam.crop_many(rgb, K, self.uvz)
        rois *= m[..., None]  # 0 outside the mask (a product: boolean indexing is slower)
        return rois, m, d

    def _encode(self, rois: np.ndarray) -> torch.Tensor:
        """Unit codes (N, D) float32 of RoIs (N, S, S, 3) uint8, ``ENCODE_CHUNK`` RoIs per call."""
        return torch.cat([self._encode_chunk(roi_tensor(rois[i : i + ENCODE_CHUNK])) for i in range(0, len(rois), ENCODE_CHUNK)])

    def _encode_chunk(self, x: torch.Tensor) -> torch.Tensor:
        if not self._bf16:
            # a probe's one RoI from a plain tensor, as the gate's: 2.8 against 8.4 ms (AVX2, float32)
            return encode_tensor(self.net, x)
        with autocast("bf16"):
            codes = self.net.encode(x).float()
        return torch.nn.functional.normalize(codes, dim=1)

    def _cells_with_mass(self) -> torch.Tensor | None:
        """Indices of the grid cells where some particle's prior reaches ``prior_floor`` of the largest; None when that is most cells (the dense path is cheaper).

        A tracked object's distributions sit around one rotation, a few hundred of the
        grid's cells: the likelihood elsewhere would be multiplied by (almost) zero.
        """
        floor = self.settings.prior_floor
        if floor <= 0:
            return None
        peak = self.rotations.amax(0)
        cells = torch.nonzero(peak >= floor * float(peak.max())).squeeze(1)
        return cells if len(cells) < 0.5 * self.grid.size else None

    def _likelihood(self, sim: torch.Tensor, top: float | None = None) -> torch.Tensor:
        """exp(−½ ((1 − s/s_max)/σ)²) for similarities (N, G), computed in place (``sim`` is consumed); ``top``: s_max when ``sim`` is a part."""
        top = max(float(sim.max()) if top is None else top, 1e-6)
        # the exponent floored at −87 (e^−87 ≈ 1.6e-38, about the smallest normal float32): below it torch's exp takes
        # a slow path for denormal results, ten times slower over the whole grid, for likelihoods that are nil anyway
        exponent = sim.mul_(-1.0 / (top * self.settings.likelihood_width)).add_(1.0 / self.settings.likelihood_width).square_().mul_(-0.5)
        return exponent.clamp_min_(LIKELIHOOD_EXPONENT_FLOOR).exp_()

    def _depth_terms(self, depth: np.ndarray, K: np.ndarray, mask: np.ndarray | None, roi_masks: np.ndarray,
                     roi_depth: np.ndarray | None) -> tuple[np.ndarray, np.ndarray]:
        """Per particle, the depth codebook's sample pixels of its RoI: (observed depth − the particle's z, valid) (N, P).

        ``roi_masks``, ``roi_depth``: what :meth:`_rois` cut (the segmentation's RoIs where ``mask`` is given; the
        depth RoIs where it is not), not cut twice.
        """
        idx = self.depth_codebook.sample_indices()
        n_p = len(self.uvz)
        if roi_depth is None:
            roi_depth = self.camera.crop_many(depth, K, self.uvz, nearest=True)
        observed = roi_depth.reshape(n_p, -1)[:, idx].astype(np.float32)
        valid = observed > 0
        if mask is not None:
            valid &= roi_masks.reshape(n_p, -1)[:, idx]
        return observed - self.uvz[:, 2:3].astype(np.float32), valid

    def _depth_factor(self, post: torch.Tensor, rows: slice, terms: tuple[np.ndarray, np.ndarray]) -> None:
        """Multiply, in place, the posteriors ``post`` of particles ``rows`` by a depth likelihood at each one's best rotations.

        Their ``depth_top_k`` best rotations' depths (from the depth codebook) are compared with the
        observed depth in the RoI (``terms``: :meth:`_depth_terms`); every other rotation gets the worst
        likelihood seen among them.
        """
        s, book = self.settings, self.depth_codebook
        obs_off, valid = terms[0][rows], terms[1][rows]
        k = min(s.depth_top_k, post.shape[1])
        top = post.topk(k, dim=1).indices  # (n, k)
        rend = book.offsets[top.numpy()].astype(np.float32)  # (n, k, P)
        both = valid[:, None, :] & np.isfinite(rend)
        diff = np.minimum(np.abs(np.nan_to_num(rend) - obs_off[:, None, :]), s.depth_clip_m)
        n = both.sum(2)
        mean = np.where(n > 0, (diff * both).sum(2) / np.maximum(n, 1), s.depth_clip_m)
        lik = torch.from_numpy(np.exp(-0.5 * (mean / s.depth_sigma_m) ** 2).astype(np.float32))  # (n, k)
        best = post.gather(1, top)
        post.mul_(lik.min(1, keepdim=True).values)  # outside the top k: the worst seen
        post.scatter_(1, top, best.mul_(lik))

    # -- estimate and resampling ---------------------------------------------------------------

    def estimate(self, K: np.ndarray) -> FilterEstimate:
        """The current estimate: weighted mean translation, mode (refined locally) of the rotation mixture."""
        w = self.weights
        uvz = (w[:, None] * self.uvz).sum(0)
        spread = float(np.sqrt((w * ((self.uvz[:, :2] - uvz[:2]) ** 2).sum(1)).sum()))
        mix = (torch.from_numpy(w.astype(np.float32))[:, None] * self.rotations).sum(0)
        R_roi = self._local_mean_rotation(mix.numpy())
        u, v, z = uvz
        T = pose_from_roi(K, u, v, z, R_roi)
        return FilterEstimate(T_cam_obj=T, uvz=uvz, score=self.last_score, spread_px=spread)

    def _local_mean_rotation(self, mix: np.ndarray) -> np.ndarray:
        """Weighted mean (quaternions, sign-aligned) of the grid rotations in the 3×3×3 cells around the mode."""
        shape = self.grid.shape
        i, j, k = np.unravel_index(int(np.argmax(mix)), shape)
        di, dj, dk = np.meshgrid([-1, 0, 1], [-1, 0, 1], [-1, 0, 1], indexing="ij")
        ii = np.clip(i + di.ravel(), 0, shape[0] - 1)
        jj = np.mod(j + dj.ravel(), shape[1])
        kk = np.mod(k + dk.ravel(), shape[2])
        flat = np.unique(np.ravel_multi_index((ii, jj, kk), shape))
        q = matrix_to_quaternion(self.grid.rotations(flat))
        centre = matrix_to_quaternion(self.grid.rotations(np.ravel_multi_index((i, j, k), shape)))
        q = q * np.sign(q @ centre + 1e-12)[:, None]
        mean = (mix[flat, None].astype(np.float64) * q).sum(0)
        if np.linalg.norm(mean) < 1e-12:
            return self.grid.rotations(np.ravel_multi_index((i, j, k), shape))
        return quaternion_to_matrix(mean / np.linalg.norm(mean))

    def _resample(self) -> None:
        """Systematic resampling, then jitter of translations and a blur of the rotation distributions."""
        s = self.settings
        n = len(self.weights)
        positions = (self.rng.random() + np.arange(n)) / n
        idx = np.minimum(np.searchsorted(np.cumsum(self.weights), positions), n - 1)
        self.uvz = self.uvz[idx] + np.column_stack([self.rng.normal(0, s.uv_noise_px, (n, 2)), self.rng.normal(0, s.z_noise_m, n)])
        self.uvz[:, 2] = np.maximum(self.uvz[:, 2], 0.05)
        # particles with one parent share one distribution: it is blurred once (the blur is per row), and the
        # motion update works on the parents only. ``idx`` is sorted, so a parent's copies are consecutive rows:
        # the parents are blurred ``STEP_CHUNK`` at a time and each chunk written straight to its copies' rows
        parents, counts = np.unique(idx, return_counts=True)
        out = torch.empty((n, self.grid.size), dtype=self.rotations.dtype)
        row = 0
        for start in range(0, len(parents), STEP_CHUNK):
            chunk = slice(start, start + STEP_CHUNK)
            blurred = smooth_rotations(self.rotations[torch.from_numpy(parents[chunk])], self.grid.shape, s.rotation_blur_passes)
            copies = int(counts[chunk].sum())
            out[row : row + copies] = blurred.repeat_interleave(torch.from_numpy(counts[chunk]), dim=0, output_size=copies)
            row += copies
        self.rotations = out
        self.weights = np.full(n, 1.0 / n)
        self._copies = idx


def smooth_rotations(dist: torch.Tensor, shape: tuple[int, int, int], passes: int = 1, side: float = 0.25) -> torch.Tensor:
    """Blur distributions (N, G) on the (elevation, azimuth, in-plane) grid with ``passes`` [a, 1 − 2a, a] kernels per axis (a = ``side``).

    One pass has variance 2a cells²: the default [1, 2, 1]/4 is close to a Gaussian of
    σ = 0.71 cells (``passes`` of them: σ = √(passes/2)); see :func:`blur_for_sigma`.
    Azimuth and in-plane rotation wrap around; elevation is clamped at the poles.
    Each distribution still sums to 1. (A separable conv3d did the same 20× slower on the CPU.)
    The distributions are blurred ``STEP_CHUNK`` at a time (each is blurred alone), so the passes stay in the caches.
    """
    if passes == 0:
        return dist
    n = dist.shape[0]
    out = torch.empty_like(dist)
    chunk = max(1, min(n, STEP_CHUNK))
    pair = torch.empty((chunk, *shape), dtype=dist.dtype)  # lo + hi: the two neighbours along the axis, summed in place (no rolled copies)
    buffers = (torch.empty_like(pair), torch.empty_like(pair))  # each blur writes into the one it does not read (never into ``dist``)
    for start in range(0, n, chunk):
        rows = min(chunk, n - start)
        v = dist[start : start + rows].reshape(rows, *shape)
        for k in range(3 * passes):
            axis, wrap = ((1, False), (2, True), (3, True))[k % 3]
            into, p = buffers[k % 2][:rows], pair[:rows]
            m = v.shape[axis]

            def at(t, begin, length, axis=axis):
                return t.narrow(axis, begin, length)

            torch.add(at(v, 0, m - 2), at(v, 2, m - 2), out=at(p, 1, m - 2))
            if wrap:
                torch.add(at(v, m - 1, 1), at(v, 1, 1), out=at(p, 0, 1))
                torch.add(at(v, m - 2, 1), at(v, 0, 1), out=at(p, m - 1, 1))
            else:  # clamped: the edge cell is its own outer neighbour
                torch.add(at(v, 0, 1), at(v, 1, 1), out=at(p, 0, 1))
                torch.add(at(v, m - 2, 1), at(v, m - 1, 1), out=at(p, m - 1, 1))
            torch.mul(v, 1.0 - 2.0 * side, out=into)
            v = into.add_(p.mul_(side))
        flat = v.reshape(rows, -1)
        torch.div(flat, flat.sum(1, keepdim=True).clamp_min(1e-30), out=out[start : start + rows])
    return out


def blur_for_sigma(sigma_rad: float, step_rad: float) -> tuple[int, float]:
    """(passes, side) of :func:`smooth_rotations` whose blur has standard deviation ``sigma_rad`` on a grid of ``step_rad`` cells."""
    var = (sigma_rad / step_rad) ** 2  # cells²
    passes = max(1, int(np.ceil(var / 0.5)))  # a ≤ 1/4 keeps the kernel non-negative and unimodal
    return passes, var / (2 * passes)


def _depth_at(depth: np.ndarray, uv: np.ndarray, fallback: float) -> np.ndarray:
    """Depth (N,) at pixels uv (N, 2) (nearest), ``fallback`` where missing or outside the image."""
    h, w = depth.shape
    u = np.rint(uv[:, 0]).astype(np.int64)
    v = np.rint(uv[:, 1]).astype(np.int64)
    inside = (u >= 0) & (u < w) & (v >= 0) & (v < h)
    d = np.full(len(uv), float(fallback))
    d[inside] = np.where(depth[v[inside], u[inside]] > 0, depth[v[inside], u[inside]], fallback)
    return d


def with_depth(settings: FilterSettings, on: bool = True) -> FilterSettings:
    """The same settings with the RGB-D likelihood switched on (or off)."""
    return replace(settings, use_depth=on)
