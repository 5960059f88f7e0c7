"""Ring way points for the wrist camera: pure geometry, checked against its definition."""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.collect.waypoints import ring_waypoints
from selfpose.geometry import invert, project, transform_points


def test_ring_points_sit_at_the_distance_and_elevation_and_look_at_the_centre():
    centre = np.array([0.5, 0.0, 0.05])
    wps = ring_waypoints(centre, np.radians(55), 0.5, 8)
    assert len(wps) == 8
    for wp in wps:
        d = wp.eye - centre
        assert np.linalg.norm(d) == pytest.approx(0.5)
        assert np.degrees(np.arcsin(d[2] / 0.5)) == pytest.approx(55.0)
        T = wp.pose
        assert np.allclose(T[:3, :3] @ T[:3, :3].T, np.eye(3), atol=1e-12)
        assert np.allclose(T[:3, 2], -d / 0.5)  # optical axis towards the centre
        K = np.array([[300.0, 0, 80], [0, 300, 60], [0, 0, 1]])
        uv = project(K, transform_points(invert(T), centre[None]))[0]
        assert np.allclose(uv, [80, 60])  # the centre is in the image centre
        assert T[2, 1] < 0  # image y (down) points down in the world: the image is upright
    az = np.degrees([wp.azimuth for wp in wps])
    assert np.allclose(np.diff(az), 45.0)  # a full ring does not repeat its start


def test_an_arc_includes_both_ends():
    wps = ring_waypoints([0, 0, 0], np.radians(30), 1.0, 5, azimuth_range=(np.pi / 2, 3 * np.pi / 2))
    assert np.degrees(wps[0].azimuth) == pytest.approx(90) and np.degrees(wps[-1].azimuth) == pytest.approx(270)
    assert np.allclose(wps[2].eye, [-np.cos(np.radians(30)), 0, 0.5], atol=1e-12)


def test_straight_down_still_gives_a_valid_pose():
    wp = ring_waypoints([0, 0, 0], np.pi / 2, 0.4, 1)[0]
    T = wp.pose
    assert np.allclose(T[:3, 2], [0, 0, -1]) and np.allclose(T[:3, 3], [0, 0, 0.4])


@pytest.mark.parametrize("kwargs", [dict(count=0), dict(distance=-1.0), dict(elevation=2.0)])
def test_bad_rings_are_refused(kwargs):
    args = dict(centre=[0, 0, 0], elevation=0.5, distance=0.5, count=4) | kwargs
    with pytest.raises(ValueError):
        ring_waypoints(**args)


def test_the_sweep_starts_at_the_standard_view_and_alternates_rings():
    from selfpose.collect.waypoints import ViewPolicy

    policy = ViewPolicy(elevations_deg=(55.0, 70.0), azimuth_range_deg=(140.0, 220.0), frame_step_deg=20.0)
    centre = np.array([0.5, 0.0, 0.0])
    views = policy.sweep(centre)
    std = policy.standard_view(centre)
    assert np.allclose(views[0].eye, std.eye)
    az = np.degrees([v.azimuth for v in views])
    el = np.degrees([v.elevation for v in views])
    assert np.allclose(az, [180, 200, 220, 220, 200, 180, 160, 140])
    assert np.allclose(el, [55] * 3 + [70] * 5)
    for v in views:
        assert np.linalg.norm(v.eye - policy.target(centre)) == pytest.approx(policy.distance_m)
    with pytest.raises(ValueError):
        ViewPolicy(elevations_deg=(95.0,))


def test_reachable_views_skip_what_the_arm_cannot_reach(cache):
    from selfpose.collect.waypoints import ViewPolicy, reachable_views
    from selfpose.world.config import WorldConfig
    from selfpose.world.factory import make_world

    with make_world(WorldConfig(seed=0), cache_dir=cache) as world:
        policy = ViewPolicy()
        views = ring_waypoints(policy.target(world.workspace.centre), np.radians(policy.elevation_deg), policy.distance_m, 4)
        ok, skipped = reachable_views(world.robot, views)
        reached = sorted(round(float(np.degrees(r.view.azimuth))) for r in ok)
        assert 180 in reached and 0 in [round(float(np.degrees(v.azimuth))) for v in skipped]  # the far side is out of reach
        for r in ok:
            T = world.robot.forward_kinematics(r.joints, frame="camera")
            assert np.linalg.norm(T[:3, 3] - r.view.eye) < 2e-3
