"""The human's side: objects dropped and settled into clutter, shuffled, cleared; bad requests refused cleanly."""

from __future__ import annotations

import numpy as np
import pybullet as p
import pytest

from selfpose.geometry import transform_points
from selfpose.interfaces import Workspace
from selfpose.objects.catalog import Catalog
from selfpose.world import WorldConfig, make_world
from selfpose.world.errors import UnknownObject, WorkspaceFull, WorldError

OBJECTS = ["sugar_box", "tomato_soup_can", "gelatin_box", "potted_meat_can"]


@pytest.fixture(scope="module")
def world(cache):
    w = make_world(WorldConfig(seed=2).with_resolution(160, 120), Catalog(cache), cache_dir=cache)
    yield w
    w.close()


def poses(world) -> dict[int, np.ndarray]:
    return {o.instance_id: world.oracle.T_base_obj(o.instance_id) for o in world.oracle.objects()}


def assert_resting_on_the_table(world):
    scene = world._scene
    t = world.config.table
    for o in world.oracle.objects():
        T = world.oracle.T_base_obj(o.instance_id)
        lowest = transform_points(T, o.model.vertices).min(0)
        assert abs(lowest[2]) < 0.006, o.name  # standing on the table top (z = 0), collision margin aside
        assert t.x_min < T[0, 3] < t.x_min + t.size[0] and abs(T[1, 3]) < t.size[1] / 2
        v, w = scene.object_speed(o.instance_id)
        assert v < 0.02 and w < 0.2, o.name
    bodies = [o.body for o in scene.objects.values()]
    for a in bodies:
        for b in bodies:
            if a < b:
                pts = p.getContactPoints(a, b, physicsClientId=scene.client)
                assert all(pt[8] > -0.003 for pt in pts)  # touching is fine, interpenetrating is not


def test_present_drops_objects_into_clutter_at_rest(world):
    assert isinstance(world.workspace, Workspace)
    names = world.workspace.present(names=OBJECTS, seed=0)
    assert sorted(names) == sorted(OBJECTS) and sorted(world.workspace.names()) == sorted(OBJECTS)
    assert [o.name for o in world.oracle.objects()] == world.workspace.names()
    assert_resting_on_the_table(world)
    c = world.workspace.centre
    xy = np.array([T[:2, 3] for T in poses(world).values()])
    assert np.all(np.abs(xy - c[:2]) < 0.35)


def test_unknown_object_is_a_clear_error_and_changes_nothing(world):
    before = poses(world)
    with pytest.raises(UnknownObject, match="unknown object 'teapot'"):
        world.workspace.present(names=["gelatin_box", "teapot"])
    after = poses(world)
    assert after.keys() == before.keys()
    assert all(np.allclose(after[i], before[i]) for i in before)
    with pytest.raises(WorldError):
        world.workspace.present()  # neither names nor count


def test_more_objects_than_fit_is_a_clear_error_and_changes_nothing(world):
    before = poses(world)
    with pytest.raises(WorkspaceFull, match="do not fit"):
        world.workspace.present(names=["cracker_box"] * 30, seed=1)
    after = poses(world)
    assert after.keys() == before.keys()
    assert all(np.allclose(after[i], before[i], atol=1e-6) for i in before)
    assert world.camera.capture().rgb.shape == (120, 160, 3)  # still usable


def test_rearrange_moves_every_object_and_keeps_them_resting(world):
    before = poses(world)
    world.workspace.rearrange(seed=7)
    after = poses(world)
    assert after.keys() == before.keys()
    moved = [np.linalg.norm(after[i][:3, 3] - before[i][:3, 3]) > 0.01 or
             not np.allclose(after[i][:3, :3], before[i][:3, :3], atol=0.05) for i in before]
    assert all(moved)
    assert_resting_on_the_table(world)


def test_clear_then_present_by_count_is_reproducible(world):
    world.workspace.clear()
    assert world.workspace.names() == [] and world.oracle.objects() == []
    first = world.workspace.present(count=3, seed=11)
    p1 = sorted((T[:3, 3] for T in poses(world).values()), key=lambda t: tuple(t))
    world.workspace.clear()
    second = world.workspace.present(count=3, seed=11)
    p2 = sorted((T[:3, 3] for T in poses(world).values()), key=lambda t: tuple(t))
    assert first == second
    assert np.allclose(np.array(p1), np.array(p2), atol=2e-3)
    world.workspace.clear()
