"""The sensor model's pure functions, on synthetic depth images with known answers."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from selfpose.geometry import intrinsics
from selfpose.world import sensor
from selfpose.world.config import CameraConfig, SensorConfig

K = intrinsics(300.0, 300.0, 79.5, 59.5)  # 160×120


def plane(z: float, shape=(120, 160)) -> np.ndarray:
    return np.full(shape, z)


def test_normals_of_a_fronto_parallel_plane_face_the_camera():
    n = sensor.surface_normals(plane(0.6), K)
    inner = n[1:-1, 1:-1].reshape(-1, 3)
    assert np.allclose(inner, [0, 0, -1], atol=1e-9)
    assert np.all(n[0] == 0) and np.all(n[:, -1] == 0)  # no full neighbourhood at the border


def test_highlight_peaks_in_the_mirror_direction():
    # light straight behind the camera: the fronto-parallel plane mirrors it at the principal point
    h = sensor.specular_highlight(plane(0.5), K, light_dir_cam=np.array([0.0, 0.0, -1.0]), shininess=200.0)
    v, u = np.unravel_index(np.argmax(h), h.shape)
    assert abs(u - K[0, 2]) <= 1 and abs(v - K[1, 2]) <= 1
    assert h.max() == pytest.approx(1.0, abs=1e-3)
    assert h[5, 5] < 0.5 * h.max()
    # a light behind the surface lights nothing
    assert np.all(sensor.specular_highlight(plane(0.5), K, np.array([0.0, 0.0, 1.0]), 50.0) == 0)


def test_stereo_occlusion_band_left_of_a_foreground_box_has_the_disparity_width():
    depth = plane(1.0)
    depth[40:80, 80:120] = 0.5
    fx, b = K[0, 0], 0.055
    occ = sensor.stereo_occlusion(depth, fx, b)
    width = fx * b * (1 / 0.5 - 1 / 1.0)  # 16.5 px
    row = occ[60]
    cols = np.nonzero(row)[0]
    assert cols.max() == 79 and len(cols) == 80 - cols.min()  # one contiguous band ending at the edge
    assert abs(len(cols) - width) <= 1
    assert not occ[10].any() and not occ[60, 80:].any()  # rows without the box, and the box itself


def test_depth_edges_mark_both_sides_of_a_jump_only():
    depth = plane(1.0)
    depth[:, 80:] = 0.9
    e = sensor.depth_edges(depth, jump=0.02)
    assert e[:, 79].all() and e[:, 80].all() and e.sum() == 2 * 120
    assert not sensor.depth_edges(depth, jump=0.2).any()


def test_disparity_quantization_steps_grow_with_depth_squared():
    fx, b, step = 300.0, 0.055, 0.125
    for z in (0.5, 1.0):
        zs = np.linspace(z - 0.01, z + 0.01, 2001)
        q = sensor.quantize_depth(zs[None], fx, b, step, unit=0.0)[0]
        levels = np.unique(q)
        expected = z**2 * step / (fx * b)
        assert np.median(np.diff(levels)) == pytest.approx(expected, rel=0.05)
    q = sensor.quantize_depth(np.array([[0.5123456, 0.0]]), fx, b, 0.0, unit=0.001)
    assert q[0, 0] == pytest.approx(0.512) and q[0, 1] == 0


def test_depth_noise_grows_with_z_squared_and_is_quantized_to_millimetres():
    cfg = SensorConfig(stereo_occlusion=False, edge_dropout=0, random_dropout=0, disparity_step_px=0.0,
                       depth_noise_correlated=0.0)
    rng = np.random.default_rng(0)
    stds = {}
    for z in (0.5, 1.0):
        d = sensor.noisy_depth(plane(z), K, cfg, rng)
        assert d.dtype == np.float32 and (d > 0).all()
        assert np.allclose(d * 1000, np.round(d * 1000), atol=1e-3)
        stds[z] = float(np.std(d - z))
        assert stds[z] == pytest.approx(cfg.depth_noise_z2 * z**2, rel=0.15)
    assert stds[1.0] / stds[0.5] == pytest.approx(4.0, rel=0.2)


def test_depth_outside_the_range_and_holes_read_zero():
    cfg = SensorConfig()
    d = sensor.noisy_depth(plane(4.0), K, cfg, np.random.default_rng(0))
    assert not d.any()
    depth = plane(0.8)
    metallic = np.zeros(depth.shape, bool)
    metallic[:, :80] = True
    d = sensor.noisy_depth(depth, K, cfg, np.random.default_rng(1), metallic=metallic,
                           highlight=np.where(metallic, 0.9, 0.0))
    assert not d[:, :80].any()  # glare above the threshold: no depth at all
    assert (d[:, 80:] > 0).mean() > 0.99


def test_disabled_sensor_returns_the_clean_images():
    cfg = SensorConfig(enabled=False)
    depth = plane(0.7)
    rgb = np.full((120, 160, 3), 100, np.uint8)
    rng = np.random.default_rng(0)
    assert np.array_equal(sensor.noisy_depth(depth, K, cfg, rng), depth.astype(np.float32))
    gains = sensor.initial_white_balance(cfg, rng)
    assert np.array_equal(sensor.noisy_color(rgb, cfg, rng, gains), rgb)


def test_white_balance_drifts_but_stays_bounded():
    cfg = dataclasses.replace(SensorConfig(), white_balance_drift=0.02)
    rng = np.random.default_rng(0)
    g = sensor.initial_white_balance(cfg, rng)
    seen = [g]
    for _ in range(500):
        g = sensor.drift_white_balance(g, cfg, rng)
        seen.append(g)
    seen = np.array(seen)
    assert np.all(np.abs(seen - 1) <= cfg.white_balance_max + 1e-12)
    assert np.ptp(seen, axis=0).min() > 0.05  # it does wander
    rgb = np.full((120, 160, 3), 100, np.uint8)
    out = sensor.noisy_color(rgb, cfg, rng, np.array([1.05, 1.0, 0.95]))
    means = out.reshape(-1, 3).mean(0)
    assert means == pytest.approx([105, 100, 95], abs=0.5)
    assert out.reshape(-1, 3).std(0) == pytest.approx([cfg.rgb_noise_std] * 3, rel=0.1)


def test_correlated_noise_is_unit_variance_and_smooth():
    n = sensor.correlated_noise(np.random.default_rng(0), (240, 320), 8.0)
    assert n.std() == pytest.approx(1.0, rel=1e-6)
    neighbour = np.corrcoef(n[:, 1:].ravel(), n[:, :-1].ravel())[0, 1]
    assert neighbour > 0.9


def test_intrinsics_scale_with_resolution():
    full = CameraConfig().K()
    half = CameraConfig(width=320, height=240).K()
    assert half[0, 0] == pytest.approx(full[0, 0] / 2)
    # pixel edges scale: centre of the image stays the centre
    assert (half[0, 2] + 0.5) * 2 == pytest.approx(full[0, 2] + 0.5)
    with pytest.raises(ValueError):
        CameraConfig(width=640, height=360)
