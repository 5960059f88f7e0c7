"""The sensor model of the wrist RGB-D camera: pure functions over numpy arrays.

A clean rendering (colour, metric depth, which pixels are metallic) goes in,
the image a D415-like stereo camera would deliver comes out. Each effect is one
function, so tests can check each and the pipeline's robustness can be studied
one effect at a time. All depths are metric z along the optical axis in metres,
0 meaning "no measurement"; images are (H, W) or (H, W, 3); pixel coordinates
follow OpenCV. Settings and defaults: :class:`selfpose.world.config.SensorConfig`.
"""

from __future__ import annotations

import numpy as np

from selfpose.geometry import backproject
from selfpose.world.config import SensorConfig

# -- geometry from depth -------------------------------------------------------------------

def surface_normals(depth: np.ndarray, K: np.ndarray) -> np.ndarray:
    """Unit surface normals (H, W, 3) in the camera frame from a depth image (H, W) in metres.

    Central differences of the back-projected points; normals face the camera.
    Pixels without a valid neighbourhood get (0, 0, 0).
    """
    pts = backproject(depth, K)
    valid = depth > 0
    dx = np.zeros_like(pts)
    dy = np.zeros_like(pts)
    dx[:, 1:-1] = pts[:, 2:] - pts[:, :-2]
    dy[1:-1, :] = pts[2:, :] - pts[:-2, :]
    ok = np.zeros_like(valid)
    ok[1:-1, 1:-1] = (valid[1:-1, 2:] & valid[1:-1, :-2] & valid[2:, 1:-1] & valid[:-2, 1:-1])
    n = np.cross(dx, dy)
    norm = np.linalg.norm(n, axis=-1, keepdims=True)
    n = np.where(norm > 1e-12, n / np.maximum(norm, 1e-12), 0.0)
    flip = np.sum(n * pts, axis=-1) > 0  # must point back towards the camera
    n[flip] *= -1
    n[~ok] = 0.0
    return n


def specular_highlight(depth: np.ndarray, K: np.ndarray, light_dir_cam: np.ndarray,
                       shininess: np.ndarray | float) -> np.ndarray:
    """Blinn-Phong highlight intensity (H, W) in [0, 1] for a directional light.

    ``light_dir_cam`` (3,) points from the scene towards the light, camera frame;
    ``shininess`` is the Phong exponent, a scalar or per pixel (H, W).
    """
    n = surface_normals(depth, K)
    pts = backproject(depth, K)
    view = -pts / np.maximum(np.linalg.norm(pts, axis=-1, keepdims=True), 1e-12)
    light = np.asarray(light_dir_cam, dtype=np.float64)
    light = light / np.linalg.norm(light)
    half = view + light
    half /= np.maximum(np.linalg.norm(half, axis=-1, keepdims=True), 1e-12)
    cos = np.clip(np.sum(n * half, axis=-1), 0.0, 1.0)
    lit = np.sum(n * light, axis=-1) > 0
    return np.where(lit, cos ** np.asarray(shininess, dtype=np.float64), 0.0)


# -- depth effects -----------------------------------------------------------------------

def stereo_occlusion(depth: np.ndarray, fx: float, baseline: float, tolerance_px: float = 0.25) -> np.ndarray:
    """Pixels (H, W) bool that the second stereo camera, ``baseline`` metres along +x, cannot see.

    A point at column u with disparity d = fx·b/z appears at u − d in the other
    camera; it is hidden there when a nearer point to its right lands at or left
    of that column. These are the invalid bands beside foreground edges.
    """
    h, w = depth.shape
    disparity = np.where(depth > 0, fx * baseline / np.maximum(depth, 1e-9), 0.0)
    x_other = np.arange(w, dtype=np.float64)[None, :] - disparity
    # smallest x_other among the pixels strictly to the right, per row
    rev = np.minimum.accumulate(x_other[:, ::-1], axis=1)[:, ::-1]
    right_min = np.full_like(x_other, np.inf)
    right_min[:, :-1] = rev[:, 1:]
    return (depth > 0) & (right_min < x_other - tolerance_px)


def depth_edges(depth: np.ndarray, jump: float) -> np.ndarray:
    """Pixels (H, W) bool next to a depth discontinuity larger than ``jump`` metres (4-neighbourhood)."""
    edges = np.zeros(depth.shape, bool)
    dz = np.abs(np.diff(depth, axis=1)) > jump
    edges[:, 1:] |= dz
    edges[:, :-1] |= dz
    dz = np.abs(np.diff(depth, axis=0)) > jump
    edges[1:, :] |= dz
    edges[:-1, :] |= dz
    return edges & (depth > 0)


def correlated_noise(rng: np.random.Generator, shape: tuple[int, int], scale_px: float) -> np.ndarray:
    """Zero-mean, unit-variance noise (H, W) correlated over about ``scale_px`` pixels."""
    import cv2

    h, w = shape
    if scale_px <= 1.0:
        return rng.standard_normal(shape)
    gh, gw = max(2, int(np.ceil(h / scale_px)) + 1), max(2, int(np.ceil(w / scale_px)) + 1)
    coarse = rng.standard_normal((gh, gw)).astype(np.float32)
    field = cv2.resize(coarse, (w, h), interpolation=cv2.INTER_CUBIC).astype(np.float64)
    std = field.std()
    return field / std if std > 0 else field


def quantize_depth(depth: np.ndarray, fx: float, baseline: float, disparity_step: float, unit: float) -> np.ndarray:
    """Quantize depth (H, W) metres in disparity (steps of ``disparity_step`` px), then to ``unit`` metres."""
    out = np.asarray(depth, dtype=np.float64).copy()
    valid = out > 0
    if disparity_step > 0:
        d = fx * baseline / out[valid]
        d = np.maximum(np.round(d / disparity_step), 1.0) * disparity_step
        out[valid] = fx * baseline / d
    if unit > 0:
        out[valid] = np.round(out[valid] / unit) * unit
    return out


def noisy_depth(depth: np.ndarray, K: np.ndarray, cfg: SensorConfig, rng: np.random.Generator,
                metallic: np.ndarray | None = None, highlight: np.ndarray | None = None) -> np.ndarray:
    """The sensor's depth image (H, W) float32 metres (0 = invalid) from a clean one.

    Args:
        depth: (H, W) true metric z, 0 where nothing was rendered.
        K: (3, 3) intrinsics.
        metallic: (H, W) bool, pixels on metallic surfaces.
        highlight: (H, W) specular highlight intensity in [0, 1] (from :func:`specular_highlight`).
    """
    depth = np.asarray(depth, dtype=np.float64)
    if not cfg.enabled:
        return depth.astype(np.float32)
    h, w = depth.shape
    fx = float(K[0, 0])
    valid = depth > 0
    holes = np.zeros((h, w), bool)
    if cfg.stereo_occlusion:
        holes |= stereo_occlusion(depth, fx, cfg.baseline_m)
    if cfg.edge_dropout > 0:
        holes |= depth_edges(depth, cfg.edge_jump_m) & (rng.random((h, w), dtype=np.float32) < cfg.edge_dropout)
    if metallic is not None:
        holes |= metallic & (rng.random((h, w), dtype=np.float32) < cfg.metallic_dropout)
        if highlight is not None:
            holes |= metallic & (highlight > cfg.specular_hole_threshold)
    if cfg.random_dropout > 0:
        holes |= rng.random((h, w), dtype=np.float32) < cfg.random_dropout
    c = float(np.clip(cfg.depth_noise_correlated, 0.0, 1.0))
    unit_noise = np.sqrt(1 - c) * rng.standard_normal((h, w), dtype=np.float32)
    if c > 0:
        unit_noise += np.sqrt(c) * correlated_noise(rng, (h, w), cfg.depth_noise_corr_px * w / 640.0)
    z = depth + cfg.depth_noise_z2 * depth**2 * unit_noise
    z = quantize_depth(np.where(valid, z, 0.0), fx, cfg.baseline_m, cfg.disparity_step_px, cfg.depth_unit_m)
    z[(z < cfg.min_depth_m) | (z > cfg.max_depth_m) | holes | ~valid] = 0.0
    return z.astype(np.float32)


# -- colour effects ------------------------------------------------------------------------

def initial_white_balance(cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """Per-channel RGB gains (3,) at start-up, around 1."""
    if not cfg.enabled:
        return np.ones(3)
    g = 1.0 + rng.normal(0.0, cfg.white_balance_std, 3)
    return np.clip(g, 1 - cfg.white_balance_max, 1 + cfg.white_balance_max)


def drift_white_balance(gains: np.ndarray, cfg: SensorConfig, rng: np.random.Generator) -> np.ndarray:
    """One frame's random-walk step of the gains (3,), kept within ``white_balance_max`` of 1."""
    if not cfg.enabled:
        return np.ones(3)
    g = gains + rng.normal(0.0, cfg.white_balance_drift, 3)
    return np.clip(g, 1 - cfg.white_balance_max, 1 + cfg.white_balance_max)


def noisy_color(rgb: np.ndarray, cfg: SensorConfig, rng: np.random.Generator, gains: np.ndarray,
                highlight: np.ndarray | None = None, metallic: np.ndarray | None = None,
                light_color: np.ndarray = np.ones(3)) -> np.ndarray:
    """The sensor's colour image (H, W, 3) uint8 from a clean rendering (H, W, 3) uint8.

    Adds the specular highlight on metallic pixels (``specular_strength`` · highlight ·
    light colour), applies the white-balance ``gains`` (3,), then Gaussian noise.
    """
    if not cfg.enabled:
        return np.asarray(rgb, dtype=np.uint8)
    img = np.asarray(rgb, dtype=np.float32)
    if highlight is not None and metallic is not None:
        spec = (np.where(metallic, highlight, 0.0) * (cfg.specular_strength * 255.0)).astype(np.float32)
        img = img + spec[..., None] * np.asarray(light_color, dtype=np.float32)[None, None, :]
    img = img * np.asarray(gains, dtype=np.float32)[None, None, :]
    if cfg.rgb_noise_std > 0:
        img += rng.standard_normal(img.shape, dtype=np.float32) * np.float32(cfg.rgb_noise_std)
    return np.clip(np.rint(img), 0, 255).astype(np.uint8)
