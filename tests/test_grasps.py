"""Precomputed grasps: antipodal, within the Panda's stroke, hand-collision-free, cached, and drawn."""

from __future__ import annotations

import sys
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pybullet_data
import pytest
import trimesh
from meshes import textured_box
from PIL import Image
from typer.testing import CliRunner

from selfpose.cli.common import run_guarded
from selfpose.cli.grasps import app
from selfpose.estimation.sdf import build_sdf, signed_distance
from selfpose.geometry import invert, make_transform
from selfpose.interaction import grasps as grasps_module
from selfpose.interaction.grasps import Grasp, GraspSettings, PandaHand, box_surface_grid, grasp_poses, grasps_in_base, hand_boxes, hand_is_free, object_grasps, sample_grasps
from selfpose.objects.catalog import Catalog
from selfpose.objects.model import Material, ObjectModel
from selfpose.rotations import random_rotations

PANDA = Path(pybullet_data.getDataPath()) / "franka_panda"
FAST = GraspSettings(contact_samples=250, approaches=8)
"""Fewer samples than the default, so the tests run in seconds; the code paths are the same."""


@pytest.fixture(scope="module")
def brick() -> ObjectModel:
    return Catalog().get("foam_brick")


@pytest.fixture(scope="module")
def brick_grasps(brick) -> list[Grasp]:
    return sample_grasps(brick, 40, FAST, seed=0)


def box_model(size) -> ObjectModel:
    v, f, _ = textured_box(size)
    normals = v / np.linalg.norm(v, axis=1, keepdims=True)
    colours = np.full((len(v), 3), 128, np.uint8)
    return ObjectModel(f"box{size[0]}", v, f, normals, None, Material(vertex_colors=colours), Material(vertex_colors=colours), size=size)


def test_the_hand_model_matches_the_panda_urdf():
    hand = PandaHand()
    joints = {j.get("name"): j for j in ET.parse(PANDA / "panda.urdf").getroot().iter("joint")}

    def xyz(joint, tag="origin"):
        return np.array([float(s) for s in joints[joint].find(tag).get("xyz").split()])

    target = joints["panda_grasptarget_hand"]
    assert (target.find("parent").get("link"), target.find("child").get("link")) == ("panda_hand", "panda_grasptarget")
    assert np.allclose(xyz("panda_grasptarget_hand"), [0, 0, hand.grasp_target_z])
    assert np.allclose(xyz("panda_finger_joint1"), [0, 0, hand.finger_joint_z])
    assert np.allclose(xyz("panda_finger_joint1", "axis"), [0, 1, 0])  # the fingers close along y
    assert np.allclose(xyz("panda_finger_joint2", "axis"), [0, -1, 0])
    assert 2 * float(joints["panda_finger_joint1"].find("limit").get("upper")) == pytest.approx(hand.max_opening)
    finger = trimesh.load(PANDA / "meshes" / "collision" / "finger.obj", force="mesh").bounds
    palm = trimesh.load(PANDA / "meshes" / "collision" / "hand.obj", force="mesh").bounds
    # each box bounds its collision mesh (to 0.5 mm)
    assert np.all(np.abs(finger[:, 0]) <= hand.finger_half_width + 5e-4)
    assert finger[1, 1] <= hand.finger_thickness + 5e-4 and finger[1, 2] <= hand.finger_length + 5e-4
    assert np.all(np.abs(palm[:, 0]) <= hand.palm_half_width + 5e-4) and np.all(np.abs(palm[:, 1]) <= hand.palm_half_length + 5e-4)
    assert palm[0, 2] >= hand.palm_z[0] - 5e-4 and palm[1, 2] <= hand.palm_z[1] + 5e-4


def test_brick_grasps_are_antipodal_within_the_stroke_and_free_of_the_hand(brick, brick_grasps):
    assert len(brick_grasps) == 40
    mesh = brick.to_trimesh()
    cone = FAST.cone_half_angle
    contacts = np.stack([g.contacts for g in brick_grasps])  # (N, 2, 3)
    assert np.abs(signed_distance(contacts.reshape(-1, 3), brick.vertices, brick.faces)).max() < 0.002
    _, _, tri = trimesh.proximity.closest_point(mesh, contacts.reshape(-1, 3))
    normals = mesh.face_normals[tri].reshape(-1, 2, 3)
    for g, n in zip(brick_grasps, normals):
        R = g.T_obj_grasp[:3, :3]
        assert np.allclose(R.T @ R, np.eye(3), atol=1e-9) and np.linalg.det(R) == pytest.approx(1.0)
        assert 0.0 < g.width <= 0.08 and g.width <= FAST.max_width
        assert 0.0 <= g.quality <= 1.0
        y = R[:, 1]
        # contact 0 (at −y) is pushed along +y against its outward normal, contact 1 along −y
        assert np.arccos(np.clip(-n[0] @ y, -1, 1)) <= cone + 1e-6
        assert np.arccos(np.clip(n[1] @ y, -1, 1)) <= cone + 1e-6
        # independently of the sampler's field: no point inside the hand's boxes is inside the brick
        for lo, hi in hand_boxes(g.width, FAST):
            grid = np.stack(np.meshgrid(*(np.linspace(lo[k], hi[k], 9) for k in range(3)), indexing="ij"), -1).reshape(-1, 3)
            inside_points = grid @ R.T + g.T_obj_grasp[:3, 3]
            assert signed_distance(inside_points, brick.vertices, brick.faces).min() > 0
    # diverse: not all at one place
    centres = grasp_poses(brick_grasps)[:, :3, 3]
    assert np.linalg.norm(centres - centres.mean(0), axis=1).max() > 0.01


def test_the_collision_check_rejects_a_hand_pushed_into_the_object(brick, brick_grasps):
    sdf = build_sdf(brick)
    T = grasp_poses(brick_grasps)
    width = np.array([g.width for g in brick_grasps])
    assert hand_is_free(T, width, brick, sdf, FAST).all()
    deeper = T.copy()
    deeper[:, :3, 3] += 0.06 * T[:, :3, 2]  # 6 cm further along the approach: the palm meets the brick
    assert not hand_is_free(deeper, width, brick, sdf, FAST).any()
    narrower = hand_is_free(T, width - 0.02, brick, sdf, FAST)  # fingers closed 1 cm inside each face
    assert not narrower.any()


def test_box_surface_grid_covers_the_surface_and_only_it():
    lo, hi = np.array([-0.01, 0.0, 0.02]), np.array([0.01, 0.03, 0.05])
    p = box_surface_grid(lo, hi, 0.004)
    on_face = np.isclose(p, lo).any(1) | np.isclose(p, hi).any(1)
    assert on_face.all() and (p >= lo - 1e-12).all() and (p <= hi + 1e-12).all()
    rng = np.random.default_rng(1)
    q = lo + rng.random((200, 3)) * (hi - lo)
    axis = rng.integers(0, 3, 200)
    q[np.arange(200), axis] = np.where(rng.random((200, 1)) < 0.5, lo, hi)[np.arange(200), axis]
    nearest = np.linalg.norm(q[:, None] - p[None], axis=2).min(1)
    assert nearest.max() <= 0.004 / np.sqrt(2) + 1e-9


def test_sampling_is_deterministic(brick):
    few = GraspSettings(contact_samples=80, approaches=4)
    a = sample_grasps(brick, 10, few, seed=3)
    b = sample_grasps(brick, 10, few, seed=3)
    assert len(a) == 10
    assert np.array_equal(grasp_poses(a), grasp_poses(b))


def test_the_cache_returns_the_same_grasps_without_recomputing(brick, tmp_path, monkeypatch):
    first = object_grasps(brick, 20, cache_dir=tmp_path, settings=FAST)
    files = list((tmp_path / "grasps").glob("*.npz"))
    assert len(files) == 1 and brick.short_hash in files[0].name
    with np.load(files[0], allow_pickle=False) as z:  # plain arrays: loads without pickle
        assert z["T_obj_grasp"].shape == (len(first), 4, 4)

    def no_sampling(*args, **kwargs):
        raise AssertionError("recomputed")

    monkeypatch.setattr(grasps_module, "sample_grasps", no_sampling)
    again = object_grasps(brick, 20, cache_dir=tmp_path, settings=FAST)
    assert np.array_equal(grasp_poses(first), grasp_poses(again))
    assert [g.width for g in first] == [g.width for g in again] and [g.quality for g in first] == [g.quality for g in again]
    with pytest.raises(AssertionError, match="recomputed"):  # other settings are another key
        object_grasps(brick, 20, cache_dir=tmp_path, settings=GraspSettings(contact_samples=251, approaches=8))


def test_an_object_too_big_for_the_hand_has_no_grasps(tmp_path):
    cube = box_model((0.3, 0.3, 0.3))
    assert sample_grasps(cube, 20, FAST) == []
    assert object_grasps(cube, 20, cache_dir=tmp_path, settings=FAST) == []
    assert object_grasps(cube, 20, cache_dir=tmp_path, settings=FAST) == []  # and from the cache
    assert grasps_in_base([], np.eye(4)).shape == (0, 4, 4)


def test_a_box_narrow_one_way_is_grasped_only_across_that_way():
    slab = box_model((0.05, 0.2, 0.2))
    found = sample_grasps(slab, 20, FAST)
    assert found
    for g in found:
        assert abs(g.T_obj_grasp[0, 1]) == pytest.approx(1.0, abs=1e-6)  # closing along x, the 5 cm side
        assert g.width == pytest.approx(0.05, abs=1e-4)


def test_grasps_in_base_composes_poses(brick_grasps):
    rng = np.random.default_rng(0)
    T_base_obj = make_transform(random_rotations(rng, 1)[0], rng.normal(size=3) * 0.3)
    T_base_grasp = grasps_in_base(brick_grasps, T_base_obj)
    assert T_base_grasp.shape == (len(brick_grasps), 4, 4)
    for g, T in zip(brick_grasps, T_base_grasp):
        assert np.allclose(T, T_base_obj @ g.T_obj_grasp)
        assert np.allclose(invert(T_base_obj) @ T, g.T_obj_grasp)
        # the contacts seen from the base are the object-frame contacts moved by the object's pose
        local = np.array([[0, -g.width / 2, 0, 1], [0, g.width / 2, 0, 1]])
        assert np.allclose((T @ local.T).T[:, :3], g.contacts @ T_base_obj[:3, :3].T + T_base_obj[:3, 3])


def test_cli_show_writes_a_png(tmp_path):
    out = tmp_path / "brick.png"
    result = CliRunner().invoke(app, ["show", "foam_brick", "--out", str(out), "--count", "8"])
    assert result.exit_code == 0, result.output
    assert "foam_brick: 8 grasps" in result.output and str(out) in result.output
    image = np.asarray(Image.open(out))
    assert image.ndim == 3 and image.shape[1] > image.shape[0]  # views side by side
    green = (image[..., 1] > 150) & (image[..., 0] < 80)  # quality-1 glyphs are green
    assert green.sum() > 100


def test_cli_unknown_object_is_one_line(monkeypatch, capsys, tmp_path):
    monkeypatch.setattr(sys, "argv", ["selfpose-grasps", "show", "no_such_object", "--out", str(tmp_path / "x.png")])
    with pytest.raises(SystemExit) as e:
        run_guarded(app)
    err = capsys.readouterr().err.strip().splitlines()
    assert e.value.code == 1 and len(err) == 1 and err[0].startswith("error: unknown object")


def test_the_pybullet_panda_hand_placed_at_brick_grasps_straddles_the_contacts_without_touching(brick, brick_grasps):
    """The real collision meshes of the URDF, placed by the URDF's joints at each grasp, opened by the clearance."""
    import pybullet as p

    client = p.connect(p.DIRECT)
    try:
        obj = p.createCollisionShape(p.GEOM_MESH, vertices=brick.vertices.tolist(), indices=brick.faces.reshape(-1).tolist(), flags=p.GEOM_FORCE_CONCAVE_TRIMESH, physicsClientId=client)
        p.createMultiBody(0, obj, physicsClientId=client)
        meshes = PANDA / "meshes" / "collision"
        parts = {name: p.createCollisionShape(p.GEOM_MESH, fileName=str(meshes / f"{name}.obj"), physicsClientId=client) for name in ("hand", "finger")}
        hand = PandaHand()

        def nearest(T_obj_grasp, width):
            """Smallest distance, metres, from the hand's and fingers' meshes to the brick (negative: penetration)."""
            q = width / 2 + FAST.opening_clearance
            T_hand = T_obj_grasp @ make_transform(np.eye(3), [0, 0, -hand.grasp_target_z])
            poses = {
                "hand": T_hand,
                "left": T_hand @ make_transform(np.eye(3), [0, q, hand.finger_joint_z]),
                "right": T_hand @ make_transform(np.diag([-1.0, -1.0, 1.0]), [0, -q, hand.finger_joint_z]),  # rpy 0 0 π
            }
            # the left finger's joint sits on the grasp frame's +y side: the fingers close along y
            assert np.allclose(invert(T_obj_grasp) @ poses["left"][:, 3], [0, q, hand.finger_joint_z - hand.grasp_target_z, 1])
            found = []
            for name, T in poses.items():
                quat = trimesh.transformations.quaternion_from_matrix(T)  # w, x, y, z
                body = p.createMultiBody(0, parts["hand" if name == "hand" else "finger"], basePosition=T[:3, 3].tolist(), baseOrientation=[*quat[1:], quat[0]], physicsClientId=client)
                found += [c[8] for c in p.getClosestPoints(body, 0, 0.05, physicsClientId=client)]
                p.removeBody(body, physicsClientId=client)
            return min(found)

        for g in brick_grasps[:12]:
            assert nearest(g.T_obj_grasp, g.width) > 0
            deeper = g.T_obj_grasp.copy()
            deeper[:3, 3] += 0.03 * deeper[:3, 2]  # 3 cm further along the approach: the check can fail
            assert nearest(deeper, g.width) < 0
    finally:
        p.disconnect(client)
