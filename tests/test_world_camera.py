"""The wrist camera: TinyRenderer geometry, the sensor model in the loop, and the oracle's truth per frame."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
import trimesh

from selfpose.geometry import backproject, invert, transform_points
from selfpose.interfaces import Frame
from selfpose.objects.catalog import Catalog
from selfpose.world import WorldConfig, make_world, noiseless
from selfpose.world.config import WorkspaceConfig
from selfpose.world.errors import FrameNotRecorded

# convex objects (no V-HACD to wait for); the tuna can is metallic
OBJECTS = ["cracker_box", "tuna_fish_can", "tomato_soup_can"]


def small_config(**kw) -> WorldConfig:
    ws = WorkspaceConfig(half_extent=(0.1, 0.13), lying_probability=0.0)
    return dataclasses.replace(WorldConfig(seed=3, workspace=ws), **kw).with_resolution(160, 120)


def look_at_clutter(world) -> None:
    c = world.workspace.centre + np.array([0.0, 0.0, 0.05])
    el, az, d = np.radians(55), np.radians(180), 0.5
    eye = c + d * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
    world.robot.move_camera_look_at(eye, c)


@pytest.fixture(scope="module")
def noisy(cache):
    world = make_world(small_config(), Catalog(cache), cache_dir=cache)
    world.workspace.present(names=OBJECTS, seed=3)
    look_at_clutter(world)
    yield world
    world.close()


@pytest.fixture(scope="module")
def clean(cache):
    world = make_world(noiseless(small_config()), Catalog(cache), cache_dir=cache)
    world.workspace.present(names=OBJECTS, seed=3)
    look_at_clutter(world)
    yield world
    world.close()


def surface_errors(frame: Frame, truth, instance_id: int, model) -> tuple[np.ndarray, np.ndarray]:
    """Distances (N,) metres of an instance's back-projected valid pixels to its true surface, and their depths."""
    m = truth.mask(instance_id) & (frame.depth > 0)
    pts_cam = backproject(frame.depth, frame.K)[m]
    pts_obj = transform_points(invert(truth.T_cam_obj[instance_id]), pts_cam)
    _, dist, _ = trimesh.proximity.closest_point(model.to_trimesh(), pts_obj)
    return dist, frame.depth[m]


def test_frame_has_the_documented_shapes_units_and_clock(noisy):
    f1 = noisy.camera.capture()
    f2 = noisy.camera.capture()
    assert type(f1) is Frame
    assert f1.rgb.shape == (120, 160, 3) and f1.rgb.dtype == np.uint8
    assert f1.depth.shape == (120, 160) and f1.depth.dtype == np.float32
    assert np.allclose(f1.K, noisy.config.camera.K()) and noisy.camera.resolution == (160, 120)
    valid = f1.depth[f1.depth > 0]
    assert 0.2 < np.median(valid) < 1.0  # metres, the clutter about 0.5 m away
    assert f2.frame_id == f1.frame_id + 1
    assert f2.timestamp - f1.timestamp == pytest.approx(noisy.config.camera.frame_interval, abs=1 / 240)
    assert f1.joint_positions.shape == (7,)


def test_noiseless_depth_back_projects_exactly_onto_the_true_surfaces(clean):
    frame = clean.camera.capture()
    truth = clean.oracle.truth(frame)
    assert set(truth.visible_ids()) == {o.instance_id for o in clean.oracle.objects()}
    for o in clean.oracle.objects():
        dist, _ = surface_errors(frame, truth, o.instance_id, o.model)
        assert len(dist) > 30, o.name
        assert np.median(dist) < 1e-4, o.name  # TinyRenderer's geometry matches K and the pose exactly
    # with a perfect robot, forward kinematics is the truth
    assert np.allclose(frame.T_base_cam, truth.T_base_cam, atol=1e-6)


def test_noisy_depth_lands_on_the_true_surfaces_within_the_sensor_noise(noisy):
    frame = noisy.camera.capture()
    truth = noisy.oracle.truth(frame)
    sensor = noisy.config.sensor
    checked = 0
    for o in noisy.oracle.objects():
        dist, z = surface_errors(frame, truth, o.instance_id, o.model)
        if len(dist) < 30:
            continue
        sigma = sensor.depth_sigma(float(np.median(z)))
        # quantization (1 mm units, disparity steps) adds at most half a unit
        assert np.median(dist) < sigma + sensor.depth_unit_m / 2, o.name
        assert np.median(dist) > 0.1 * sigma, o.name  # and there is noise
        checked += 1
    assert checked >= 2


def test_forward_kinematics_of_the_frame_drifts_by_millimetres(noisy):
    frame = noisy.camera.capture()
    truth = noisy.oracle.truth(frame)
    drift = np.linalg.norm(frame.T_base_cam[:3, 3] - truth.T_base_cam[:3, 3])
    assert 0.002 < drift < 0.015


def test_metallic_surfaces_lose_depth_and_edges_leave_holes(noisy):
    frame = noisy.camera.capture()
    truth = noisy.oracle.truth(frame)
    ids = {o.name: o.instance_id for o in noisy.oracle.objects()}
    def hole_fraction(name):
        m = truth.mask(ids[name])
        return float((frame.depth[m] == 0).mean())

    assert hole_fraction("tuna_fish_can") > 0.2
    assert hole_fraction("tuna_fish_can") > 2 * hole_fraction("cracker_box")
    holes = (frame.depth == 0).mean()
    assert 0.005 < holes < 0.25


def test_true_masks_and_silhouettes(clean):
    frame = clean.camera.capture()
    masks = clean.oracle.masks(frame)
    assert masks and all(m.dtype == bool and m.shape == (120, 160) for m in masks.values())
    for i, visible in masks.items():
        full = clean.oracle.full_mask(frame, i)
        assert (visible & full).sum() >= 0.97 * visible.sum()  # what is seen lies inside the silhouette
        assert full.sum() >= visible.sum()
    # masks agree with where the noiseless depth is nearer than the table would be
    truth = clean.oracle.truth(frame)
    assert all(np.all(frame.depth[truth.mask(i)] > 0) for i in masks)


def test_silhouettes_follow_the_pixel_centre_rule_of_a_renderer(clean, cache):
    """full_mask is what a renderer sampling pixel centres draws, not a ring wider (BOP's mask_visib / mask)."""
    from selfpose.render.renderer import Renderer

    frame = clean.camera.capture()
    truth = clean.oracle.truth(frame)
    catalog = Catalog(cache)
    with Renderer() as renderer:
        for i, name in truth.names.items():
            drawn = renderer.render(truth.K, (160, 120), [(catalog.get(name), truth.T_cam_obj[i])]).mask > 0
            full = clean.oracle.full_mask(frame, i)
            assert drawn.sum() > 100
            assert (drawn & full).sum() / (drawn | full).sum() > 0.96, name  # a one-pixel ring: 0.91–0.96


def test_oracle_refuses_frames_it_did_not_take(clean):
    frame = clean.camera.capture()
    forged = dataclasses.replace(frame, timestamp=frame.timestamp + 1.0)
    with pytest.raises(FrameNotRecorded):
        clean.oracle.truth(forged)
    clean.oracle.truth(frame)  # the real one still works
