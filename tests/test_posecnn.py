"""PoseCNN's rotation head: its losses, RoI pooling, overfitting eight images, checkpoints, and the pose from a detection."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from selfpose.data.backgrounds import random_texture
from selfpose.data.synthetic import SyntheticConfig, SyntheticScenes, textured_model
from selfpose.estimation.posecnn import detection_pose
from selfpose.evaluate.pose_error import rotation_error
from selfpose.geometry import intrinsics, make_transform, project
from selfpose.objects.model import Symmetry
from selfpose.objects.symmetry import symmetry_rotations
from selfpose.perception.checkpoint import CheckpointError
from selfpose.perception.hough import Detection
from selfpose.perception.roi import camera_rotation, roi_rotation
from selfpose.perception.rotation_head import (
    load_rotation_head,
    loss_kind,
    loss_points,
    mask_box,
    padded_input,
    point_matching_loss,
    predict_rotations,
    roi_align,
    rotation_loss,
    shape_match_loss,
)
from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig
from selfpose.rotations import matrix_to_quaternion, random_rotations, rot_x, rot_z
from selfpose.train.profiles import RotationHeadTraining
from selfpose.train.rotation_head import train_rotation_head

# networks trained in the test: `make test-isa` runs these again on a second CPU code path
pytestmark = pytest.mark.trains_networks

TINY_SCENES = SyntheticConfig(width=64, height=48, objects_per_scene=(1, 2), distractors_per_scene=(0, 1), camera_distance=(0.35, 0.5), pool_size=4)


def _model(mesh, symmetry: Symmetry, seed: int = 0):
    return replace(textured_model(f"shape{seed}", mesh, random_texture(np.random.default_rng(seed), 64)), symmetry=symmetry)


def _t(R) -> torch.Tensor:
    return torch.as_tensor(np.asarray(R), dtype=torch.float64)


def test_shape_match_loss_is_zero_at_a_rotation_the_symmetry_allows_and_positive_without_symmetry():
    R_true = random_rotations(np.random.default_rng(1), 1)[0]
    brick = _model(trimesh.creation.box(extents=(0.1, 0.06, 0.04)), Symmetry.DISCRETE)
    can = _model(trimesh.creation.cylinder(radius=0.03, height=0.1, sections=24), Symmetry.AXIAL, seed=1)
    for model, S in ((brick, rot_z(np.pi)), (brick, rot_x(np.pi)), (can, rot_z(2 * np.pi / 24 * 5))):
        pts = _t(loss_points(model))[None]
        equivalent = _t(R_true @ S)[None]
        assert shape_match_loss(equivalent, _t(R_true)[None], pts).item() < 1e-12
        assert point_matching_loss(equivalent, _t(R_true)[None], pts).item() > 1e-4  # the rotation is a different one
    # a rotation the brick's shape does not allow costs, even for ShapeMatch
    pts = _t(loss_points(brick))[None]
    assert shape_match_loss(_t(R_true @ rot_z(np.pi / 2))[None], _t(R_true)[None], pts).item() > 1e-4

    # The loss a model gets follows its symmetry: the same 180° turn costs nothing for the
    # symmetric brick (either symmetric loss) and is penalised for the brick marked as not
    # symmetric (its texture breaks the shape's symmetry).
    plain = _model(trimesh.creation.box(extents=(0.1, 0.06, 0.04)), Symmetry.NONE)
    group = _t(symmetry_rotations(brick))[None]
    assert len(group[0]) == 4  # a box of three different sides: the identity and three half turns
    for turn, equivalent in ((rot_z(np.pi), True), (rot_x(np.pi / 2), False)):
        q = torch.tensor(np.array([matrix_to_quaternion(R_true @ turn)]))
        for model, symmetric_loss in ((brick, "group"), (brick, "shape_match"), (plain, "group")):
            kind = torch.tensor([loss_kind(model, symmetric_loss)])
            loss = rotation_loss(q, _t(R_true)[None], _t(loss_points(model))[None], kind, group).item()
            want_zero = equivalent and model is brick
            assert (loss < 1e-12) if want_zero else (loss > 1e-5), (model.symmetry, symmetric_loss, loss)


def test_roi_align_of_a_box_reads_the_features_under_it():
    # A feature map equal to the x coordinate of each cell centre (edge pixels of a 64-wide input at half resolution).
    w, h = 32, 24
    xs = (torch.arange(w, dtype=torch.float64) + 0.5) * 2  # input pixels at cell centres
    features = xs.view(1, 1, 1, w).expand(1, 1, h, w).contiguous()
    box = torch.tensor([[10.0, 8.0, 30.0, 28.0]], dtype=torch.float64)
    out = roi_align(features, box, torch.zeros(1, dtype=torch.int64), (64, 48), pool=4)
    # bin centres at x = 10 + 20 · (k + 0.5) / 4; a linear map is sampled exactly
    np.testing.assert_allclose(out[0, 0, 0].numpy(), 10 + 20 * (np.arange(4) + 0.5) / 4, atol=1e-9)


def test_the_pose_of_a_detection_is_its_centre_at_the_predicted_depth_with_the_ray_s_rotation():
    K = intrinsics(300.0, 300.0, 159.5, 119.5)
    T = make_transform(random_rotations(np.random.default_rng(4), 1)[0], [0.12, -0.08, 0.55])
    u, v = project(K, T[:3, 3][None])[0]
    det = Detection(label=1, center=(float(u), float(v)), box=(0, 0, 1, 1), score=1.0, mask=np.zeros((2, 2), bool), depth=0.55, votes=10)
    R_roi = roi_rotation(K, u, v, T[:3, :3])
    assert np.degrees(np.arccos(np.clip((np.trace(R_roi.T @ T[:3, :3]) - 1) / 2, -1, 1))) > 5  # off axis the two differ
    np.testing.assert_allclose(detection_pose(K, det, 0.55, R_roi), T, atol=1e-9)


@pytest.fixture(scope="module")
def renderer():
    from selfpose.render.renderer import Renderer

    with Renderer() as r:
        yield r


def _calibrate_batch_norm(net: SegmentationNet, samples) -> None:
    """Batch-norm statistics of ``net`` from one pass over ``samples`` (then eval mode)."""
    x, _ = padded_input(net, np.stack([s.rgb for s in samples]), np.stack([s.depth for s in samples]))
    for m in net.modules():
        if isinstance(m, torch.nn.BatchNorm2d):
            m.reset_running_stats()
            m.momentum = None  # a cumulative average: one pass sets them
    net.train()
    with torch.no_grad():
        net(x)
    net.eval()


@pytest.fixture
def one_thread():
    # Tensors this small gain nothing from a second thread, and on a loaded 2-core machine the
    # threads' hand-offs made the 300 steps take 71 s instead of 2.4 s (measured).
    before = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(before)


def test_the_decoder_head_overfits_eight_synthetic_images_and_refuses_other_features(tmp_path, renderer, one_thread):
    models = [
        _model(trimesh.creation.box(extents=(0.08, 0.05, 0.12)), Symmetry.NONE, seed=3),
        _model(trimesh.creation.box(extents=(0.1, 0.06, 0.03)).subdivide(), Symmetry.DISCRETE, seed=4),
    ]
    models = [replace(m, name=f"box{i}") for i, m in enumerate(models)]
    torch.manual_seed(0)
    seg = SegmentationNet(SegmentationNetConfig(num_classes=2, width=8, stages=2, use_depth=True))
    scenes = SyntheticScenes(models, TINY_SCENES, seed=5, renderer=renderer)
    samples = [scenes.sample(i, visibility=False) for i in range(8)]
    _calibrate_batch_norm(seg, samples)  # an untrained network's running statistics would shrink its features to ~1e-4
    cfg = RotationHeadTraining(features="decoder", steps=300, batch_size=8, lr=1e-3, levels=2, pool=5, conv=32, hidden=128, box_jitter=0.0, min_pixels=20, scenes=8, checkpoint_every=400)
    path = train_rotation_head(seg, models, cfg, synthetic=TINY_SCENES, seed=5, out_dir=tmp_path, progress=False, renderer=renderer)
    head, meta = load_rotation_head(path, seg, ["box0", "box1"])
    assert meta["provenance"]["parent"] is None

    errors = []
    for s in samples:
        for k, o in enumerate(s.objects):
            mask = s.instances == k + 1
            if mask.sum() < cfg.min_pixels:
                continue
            R_roi = predict_rotations(head, seg, s.rgb, s.depth, mask_box(mask)[None], np.array([o.label]), (TINY_SCENES.width, TINY_SCENES.height))[0]
            R_est = camera_rotation(s.K, *o.center, R_roi)
            errors.append(np.degrees(rotation_error(R_est, o.T_cam_obj[:3, :3], models[o.label - 1])))
    assert len(errors) >= 8
    assert max(errors) < 10.0, np.round(errors, 1)

    other = SegmentationNet(SegmentationNetConfig(num_classes=2, width=8, stages=2, use_depth=True))
    with pytest.raises(CheckpointError, match="other segmentation weights"):
        load_rotation_head(path, other, ["box0", "box1"])
    with pytest.raises(CheckpointError, match="regresses rotations of"):
        load_rotation_head(path, seg, ["box1", "box0"])


def test_the_roi_head_overfits_eight_rendered_rois_per_object_and_reads_them_from_a_frame(tmp_path, renderer, one_thread, cache):
    from selfpose.data.roi_views import RoiViews
    from selfpose.objects.catalog import Catalog
    from selfpose.perception.roi import roi_tensor
    from selfpose.perception.rotation_head import predict_roi_rotations
    from selfpose.rotations_torch import quaternion_to_matrix

    catalog = Catalog(cache)
    models = [catalog.get("cracker_box"), catalog.get("foam_brick")]  # no symmetry; a finite group
    cfg = RotationHeadTraining(features="roi", steps=250, lr=1e-3, roi_size=32, trunk=(16, 32, 32), hidden=64, rois_per_class=8, scenes=1, checkpoint_every=1000)
    path = train_rotation_head(None, models, cfg, synthetic=TINY_SCENES, seed=3, out_dir=tmp_path, progress=False, renderer=renderer)
    other = SegmentationNet(SegmentationNetConfig(num_classes=2, width=8, stages=2))
    head, meta = load_rotation_head(path, other, [m.name for m in models])  # it reads no decoder maps: any segmentation network
    assert "segmentation_weights" not in meta and meta["net"]["features"] == "roi"

    errors = []
    for label, m in enumerate(models, start=1):
        inputs, _, R = RoiViews(m, cfg.roi_size, cfg.render_depth, seed=3, augmentation=cfg.augmentation, renderer=renderer, reuse_renders=True).batch(0, 8)
        with torch.no_grad():
            R_est = quaternion_to_matrix(head.forward_rois(roi_tensor(inputs), torch.full((8,), label)).double()).numpy()
        errors += [np.degrees(rotation_error(a, b, m)) for a, b in zip(R_est, R)]
    assert max(errors) < 10.0, np.round(errors, 1)

    # in a frame: the RoI cut at an object's centre and depth is the training view of its RoI rotation, and the head reads that cut
    K = intrinsics(300.0, 300.0, 159.5, 119.5)
    views = RoiViews(models[0], cfg.roi_size, cfg.render_depth, seed=3, renderer=renderer)
    R_roi = random_rotations(np.random.default_rng(1), 1)[0]
    u, v, z = 230.0, 80.0, 0.55  # off the optical axis: the RoI's rotation differs from the camera's
    T = make_transform(camera_rotation(K, u, v, R_roi), z * np.linalg.inv(K) @ [u, v, 1.0])
    frame = renderer.render(K, (320, 240), [(models[0], T)])
    camera = head.roi_camera(models[0])
    cut = camera.crop(frame.mask, K, u, v, z, nearest=True) > 0
    view = renderer.render(views.K, (cfg.roi_size, cfg.roi_size), [(models[0], views.poses(R_roi[None])[0])]).mask > 0
    assert (cut & view).sum() / (cut | view).sum() > 0.9
    R_pred = predict_roi_rotations(head, models, frame.rgb, K, [frame.mask > 0], np.array([[u, v, z]]), np.array([1]))[0]
    with torch.no_grad():
        q = head.forward_rois(roi_tensor(camera.crop(frame.rgb, K, u, v, z, mask=frame.mask > 0)[None]), torch.tensor([1]))
    assert np.allclose(R_pred, quaternion_to_matrix(q.double()).numpy()[0], atol=1e-5)


# -- fine-tuning on a collected BOP dataset --------------------------------------------------------

BOP_W, BOP_H = 128, 96
BOP_K = intrinsics(120.0, 120.0, 63.5, 47.5)
TABLE_M = 0.45
T_BASE_CAM = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, TABLE_M], [0, 0, 0, 1.0]])  # looking straight down


def _collected(root, models, renderer):
    """A collected dataset of 2 scenes × 2 images of the two catalog objects, turned differently in each image."""
    from selfpose.data.bop_writer import BopWriter

    with BopWriter(root, models, renderer=renderer) as writer:
        for s in range(2):
            with writer.begin_scene() as scene:
                for i in range(2):
                    R = rot_x(np.pi) @ rot_x(0.3 * (2 * s + i)) @ rot_z(0.7 * (2 * s + i))
                    labels = [("foam_brick", make_transform(R, [-0.05, 0.0, 0.40])), ("cracker_box", make_transform(R, [0.07, 0.01, 0.36]))]
                    out = renderer.render(BOP_K, (BOP_W, BOP_H), [(models[n], T) for n, T in labels])
                    depth = np.where(out.depth > 0, out.depth, TABLE_M).astype(np.float32)
                    scene.add_image(out.rgb, depth, BOP_K, T_BASE_CAM, labels)
    return root


def test_finetuning_the_head_on_collected_images_lowers_its_loss_there_and_records_provenance(tmp_path, renderer, cache, one_thread):
    from selfpose.data.bop import dataset_scenes
    from selfpose.data.collected import CollectedScenes, scenes_hash
    from selfpose.objects.catalog import Catalog
    from selfpose.perception.checkpoint import load_checkpoint
    from selfpose.perception.codebook import weights_hash
    from selfpose.train.rotation_head import RoiBatches, finetune_rotation_head, head_loss

    catalog = Catalog(cache)
    models = {n: catalog.get(n) for n in ("foam_brick", "cracker_box")}
    order = list(models.values())
    scenes = dataset_scenes(_collected(tmp_path / "ds", models, renderer))
    real = CollectedScenes(scenes, list(models), (TINY_SCENES.width, TINY_SCENES.height))
    torch.manual_seed(0)
    seg = SegmentationNet(SegmentationNetConfig(num_classes=2, width=8, stages=2, use_depth=True))
    _calibrate_batch_norm(seg, [real.sample(i) for i in range(len(real))])
    cfg = RotationHeadTraining(features="decoder", steps=5, batch_size=4, levels=2, pool=5, conv=16, hidden=64, min_pixels=10, checkpoint_every=100,
                               finetune_steps=80, finetune_lr=2e-3, real_fraction=0.5)
    parent = train_rotation_head(seg, order, cfg, synthetic=TINY_SCENES, out_dir=tmp_path / "parent", progress=False, renderer=renderer)

    every_real = RoiBatches(seg, order, cfg, lambda i: [(None, lambda k=k: real.sample(k)) for k in range(len(real))], seed=0)(0)
    assert len(every_real["labels"]) == 8  # both objects in each of the 4 images

    def loss_on_real(path) -> float:
        head, _ = load_rotation_head(path, seg, list(models))
        with torch.no_grad():
            return float(head_loss(head)(every_real)["rotation"])

    data = {"kind": "collected", "hash": scenes_hash(scenes), "images": len(real)}
    tuned = finetune_rotation_head(parent, seg, order, cfg, real, data, synthetic=TINY_SCENES, cache_dir=tmp_path / "cache", progress=False, renderer=renderer)
    assert loss_on_real(tuned) < 0.5 * loss_on_real(parent)
    ckpt = load_checkpoint(tuned, "rotation_head")
    parent_head, _ = load_rotation_head(parent, seg, list(models))
    assert ckpt.provenance["parent"] == weights_hash(parent_head) == ckpt.meta["finetune"]["parent"]
    assert ckpt.provenance["data"]["hash"] == scenes_hash(scenes) and ckpt.step == cfg.finetune_steps
    # the same fine-tuning again is the same file, not trained again
    again = finetune_rotation_head(parent, seg, order, cfg, real, data, synthetic=TINY_SCENES, cache_dir=tmp_path / "cache", progress=False, renderer=renderer)
    assert again == tuned and load_checkpoint(again, "rotation_head").step == cfg.finetune_steps


def test_finetuning_the_roi_head_on_collected_labels_lowers_its_loss_on_their_rois(tmp_path, renderer, cache, one_thread):
    from selfpose.data.bop import dataset_scenes
    from selfpose.data.collected import scenes_hash
    from selfpose.data.roi_views import RoiViews
    from selfpose.objects.catalog import Catalog
    from selfpose.perception.checkpoint import load_checkpoint
    from selfpose.train.finetune import real_rois
    from selfpose.train.rotation_head import ImageRoiBatches, finetune_roi_head, head_loss

    catalog = Catalog(cache)
    models = {n: catalog.get(n) for n in ("foam_brick", "cracker_box")}
    order = list(models.values())
    scenes = dataset_scenes(_collected(tmp_path / "ds", models, renderer))
    cfg = RotationHeadTraining(features="roi", steps=5, roi_size=32, trunk=(16, 32, 32), hidden=64, rois_per_class=4, checkpoint_every=1000,
                               finetune_steps=60, finetune_lr=2e-3, real_fraction=0.5)
    parent = train_rotation_head(None, order, cfg, synthetic=TINY_SCENES, out_dir=tmp_path / "parent", progress=False, renderer=renderer)
    head, _ = load_rotation_head(parent, None, list(models))
    real = [real_rois(m, head.roi_camera(m), scenes, RoiViews(m, cfg.roi_size, cfg.render_depth, renderer=renderer), 0.0) for m in order]
    assert [len(r) for r in real] == [4, 4]  # every label of the 4 images
    every_real = ImageRoiBatches(order, cfg, [lambda i, r=r: (r.inputs, r.targets, r.rotations) for r in real])(0)

    def loss_on_real(path) -> float:
        h, _ = load_rotation_head(path, None, list(models))
        with torch.no_grad():
            return float(head_loss(h)(every_real)["rotation"])

    tuned = finetune_roi_head(parent, order, cfg, scenes, min_visible=0.0, cache_dir=tmp_path / "cache", progress=False, renderer=renderer)
    assert loss_on_real(tuned) < 0.5 * loss_on_real(parent)
    ckpt = load_checkpoint(tuned, "rotation_head")
    assert ckpt.provenance["data"]["hash"] == scenes_hash(scenes) and ckpt.step == cfg.finetune_steps


# -- the command line -------------------------------------------------------------------------------

@pytest.mark.parametrize("args, message", [
    (["--method", "icp"], "--method must be one of rbpf, posecnn"),
    (["--refine"], "--refine goes with --method posecnn"),
    (["--method", "posecnn", "--particles", "50"], "--particles is a setting of the particle filter"),
    (["--method", "posecnn", "--no-refine"], "--no-refine is a setting of the particle filter"),
])
def test_estimate_refuses_settings_of_the_other_method_in_one_line(tmp_path, monkeypatch, capsys, args, message):
    import sys

    from selfpose.cli import app
    from selfpose.cli.common import run_guarded

    monkeypatch.setattr(sys, "argv", ["selfpose", "estimate", "--world", "--out", str(tmp_path / "out"), *args])
    with pytest.raises(SystemExit) as e:
        run_guarded(app)
    err = [line for line in capsys.readouterr().err.splitlines() if line.strip()]
    assert e.value.code == 1 and len(err) == 1 and message in err[0], err
    assert not (tmp_path / "out").exists()
