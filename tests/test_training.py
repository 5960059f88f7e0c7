"""Perception training with tiny settings: losses fall, a tiny network overfits, checkpoints fail loudly."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
import trimesh

from selfpose.data.backgrounds import random_texture
from selfpose.data.synthetic import SyntheticConfig, SyntheticScenes, textured_model
from selfpose.evaluate.perception import SegmentationScore
from selfpose.perception.autoencoder import AutoencoderConfig
from selfpose.perception.checkpoint import CheckpointError
from selfpose.perception.codebook import build_codebook, rotate_in_plane
from selfpose.perception.models import load_autoencoder, load_segmentation
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig, halve_targets, predict, segmentation_loss
from selfpose.precision import cpu_has_bf16, resolve
from selfpose.rotations import rot_z
from selfpose.train.autoencoder import train_autoencoder
from selfpose.train.profiles import AutoencoderTraining, SegmentationTraining
from selfpose.train.segmentation import SceneBatches, batch_tensors, rotate_batch, train_segmentation

# networks trained in the test: `make test-isa` runs these again on a second CPU code path
pytestmark = pytest.mark.trains_networks

TINY_SCENES = SyntheticConfig(width=64, height=48, objects_per_scene=(1, 2), distractors_per_scene=(0, 1), camera_distance=(0.35, 0.5), pool_size=4)


@pytest.fixture(scope="module")
def boxes():
    rng = np.random.default_rng(3)
    sizes = [(0.08, 0.05, 0.12), (0.06, 0.06, 0.06)]
    return [textured_model(f"box{i}", trimesh.creation.box(extents=s), random_texture(rng, 64)) for i, s in enumerate(sizes)]


@pytest.fixture(scope="module")
def renderer():
    from selfpose.render.renderer import Renderer

    with Renderer() as r:
        yield r


def _loss_curve(path):
    import json

    return [json.loads(line) for line in path.read_text().splitlines()]


PRECISIONS = ["fp32", pytest.param("bf16", marks=pytest.mark.skipif(not cpu_has_bf16(), reason="this CPU has no native bfloat16"))]


@pytest.mark.parametrize("precision", PRECISIONS)
def test_segmentation_training_lowers_the_loss_and_resumes(tmp_path, boxes, renderer, precision):
    cfg = SegmentationTraining(steps=40, batch_size=4, width=8, stages=2, checkpoint_every=20, precision=precision, synthetic=TINY_SCENES)
    ckpt = train_segmentation(boxes, replace(cfg, steps=20), out_dir=tmp_path, progress=False, renderer=renderer)
    first = _loss_curve(tmp_path / "segmentation_log.jsonl")
    assert [r["step"] for r in first] == [10, 20]
    # Resuming continues from step 20 (same data indices), it does not start over.
    ckpt = train_segmentation(boxes, cfg, out_dir=tmp_path, progress=False, renderer=renderer)
    rows = _loss_curve(tmp_path / "segmentation_log.jsonl")
    assert [r["step"] for r in rows] == [10, 20, 30, 40]
    assert np.mean([r["total"] for r in rows[2:]]) < rows[0]["total"]
    assert (tmp_path / "segmentation_loss.png").stat().st_size > 1000
    net, meta = load_segmentation(ckpt)
    assert meta["classes"] == ["box0", "box1"]
    assert meta["provenance"] == {"parent": None, "data": {"kind": "synthetic", "seed": 0}}
    assert isinstance(net, SegmentationNet)


def test_a_turned_batch_is_the_batch_of_the_scenes_seen_by_a_camera_rolled_180_degrees(boxes, renderer):
    scenes = SyntheticScenes(boxes, TINY_SCENES, seed=7, renderer=renderer)
    samples = [scenes.sample(i, visibility=False) for i in range(3)]
    w, h = TINY_SCENES.width, TINY_SCENES.height
    roll = np.diag([-1.0, -1.0, 1.0, 1.0])  # T_rolled_cam: 180° about the optical axis

    def rolled(s):
        objects = []
        for o in s.objects:
            T = roll @ o.T_cam_obj
            u, v, z = s.K @ T[:3, 3]
            assert np.allclose((u / z, v / z), (w - 1 - o.center[0], h - 1 - o.center[1]))
            objects.append(replace(o, T_cam_obj=T, center=(u / z, v / z)))
        def turn(a):
            return np.ascontiguousarray(a[::-1, ::-1])

        return replace(s, rgb=turn(s.rgb), depth=turn(s.depth), labels=turn(s.labels), instances=turn(s.instances), objects=objects)

    got = rotate_batch(batch_tensors(samples, use_depth=True))
    want = batch_tensors([rolled(s) for s in samples], use_depth=True)
    assert got.keys() == want.keys()
    for k in want:
        torch.testing.assert_close(got[k], want[k], atol=1e-6, rtol=0, msg=k)
    assert (want["directions"][:, 0] != 0).any()


@pytest.mark.parametrize("reuse", [False, True])
def test_scene_batches_are_pure_in_the_step_and_keep_only_what_the_next_step_needs(boxes, renderer, reuse):
    scenes = SyntheticScenes(boxes, TINY_SCENES, seed=8, renderer=renderer)
    batches = SceneBatches(scenes, batch_size=4, use_depth=True, reuse_rotated=reuse)
    seen = [batches(i) for i in range(4)]
    assert len(batches.cached) == (1 if reuse else 0)
    for b in seen:
        assert b["rgb"].shape[0] == 4
    if reuse:  # the second half of step 3 is step 2's new scenes, turned by 180°
        for k, v in rotate_batch(seen[2]).items():
            torch.testing.assert_close(seen[3][k][2:], v[:2], msg=k)
    else:
        want = batch_tensors([scenes.sample(12 + j, visibility=False) for j in range(4)], use_depth=True)
        for k in want:
            torch.testing.assert_close(seen[3][k], want[k], msg=k)
    # A fresh source asked for step 3 alone gives the same batch.
    again = SceneBatches(scenes, batch_size=4, use_depth=True, reuse_rotated=reuse)(3)
    for k in again:
        torch.testing.assert_close(again[k], seen[3][k], msg=k)


def test_half_resolution_targets_take_each_block_s_majority_class_and_its_pixels_only():
    labels = torch.zeros(1, 4, 4, dtype=torch.int64)
    labels[0, :2, :2] = 1  # block (0, 0): all class 1
    labels[0, :2, 2:] = torch.tensor([[1, 2], [2, 2]])  # block (0, 1): class 2 in three pixels
    labels[0, 2:, :2] = torch.tensor([[1, 0], [0, 0]])  # block (1, 0): background wins
    labels[0, 2:, 2:] = torch.tensor([[1, 1], [0, 0]])  # block (1, 1): a tie goes to background
    directions = torch.zeros(1, 2, 4, 4)
    directions[0, 0][labels[0] == 1] = 1.0  # class 1 points right (+u)
    directions[0, 1][labels[0] == 2] = 1.0  # class 2 points down (+v)
    depth = labels.float() * 0.5  # class 1 at 0.5 m, class 2 at 1 m
    half, dirs, z = halve_targets(labels, directions, depth, num_classes=2)
    assert half.tolist() == [[[1, 2], [0, 0]]]
    torch.testing.assert_close(dirs[0, :, 0, 0], torch.tensor([1.0, 0.0]))
    torch.testing.assert_close(dirs[0, :, 0, 1], torch.tensor([0.0, 1.0]))  # the class-1 pixel is left out
    assert (dirs[0, :, 1] == 0).all() and (z[0, 1] == 0).all()
    torch.testing.assert_close(z[0, 0], torch.tensor([0.5, 1.0]))
    with pytest.raises(ValueError, match="even"):
        halve_targets(labels[:, :3], directions[:, :, :3], depth[:, :3], num_classes=2)


def test_half_resolution_loss_trains_on_the_network_s_own_grid(tmp_path, boxes, renderer):
    cfg = SegmentationTraining(steps=40, batch_size=4, width=8, stages=2, half_resolution_loss=True, precision="fp32", synthetic=TINY_SCENES)
    batch = SceneBatches(SyntheticScenes(boxes, TINY_SCENES, seed=0, renderer=renderer), 4, False, False, half_targets=True)(0)
    h, w = TINY_SCENES.height, TINY_SCENES.width
    assert batch["rgb"].shape[-2:] == (h, w) and batch["labels"].shape[-2:] == (h // 2, w // 2)
    net = SegmentationNet(SegmentationNetConfig(num_classes=2, width=8, stages=2))
    assert net(batch["rgb"], full_size=False)["logits"].shape[-2:] == (h // 2, w // 2)
    train_segmentation(boxes, cfg, out_dir=tmp_path, progress=False, renderer=renderer)
    rows = _loss_curve(tmp_path / "segmentation_log.jsonl")
    assert np.mean([r["total"] for r in rows[2:]]) < rows[0]["total"]
    net, _ = load_segmentation(tmp_path / "segmentation.pt")
    assert predict(net, np.zeros((h, w, 3), np.uint8), np.ones((h, w), np.float32))["labels"].shape == (h, w)  # inference at full size


def test_tiny_segmentation_network_overfits_eight_images(boxes, renderer):
    torch.manual_seed(0)
    scenes = SyntheticScenes(boxes, TINY_SCENES, seed=5, renderer=renderer)
    samples = [scenes.sample(i) for i in range(8)]
    batch = batch_tensors(samples)
    net = SegmentationNet(SegmentationNetConfig(num_classes=2, width=16, stages=2))
    opt = torch.optim.Adam(net.parameters(), lr=3e-3)
    net.train()
    for _ in range(250):
        out = net(batch["rgb"])
        loss = segmentation_loss(out, batch["labels"], batch["directions"], batch["centre_depth"])["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()
    score = SegmentationScore(["box0", "box1"])
    for s in samples:
        score.add(predict(net, s.rgb)["labels"], s.labels)
    assert score.mean_f1() >= 0.9, score.f1()


@pytest.mark.parametrize("precision", PRECISIONS)
def test_autoencoder_training_lowers_the_reconstruction_loss(tmp_path, boxes, renderer, precision):
    cfg = AutoencoderTraining(steps=30, batch_size=8, net=AutoencoderConfig(roi_size=32, code_dim=16, width=8), checkpoint_every=30, precision=precision)
    path = train_autoencoder(boxes[0], cfg, out_dir=tmp_path, progress=False, renderer=renderer)
    rows = _loss_curve(tmp_path / "autoencoder_log.jsonl")
    assert rows[-1]["reconstruction"] < rows[0]["reconstruction"]
    net, meta = load_autoencoder(path)
    assert meta["object"] == "box0" and net.cfg.code_dim == 16


def test_codebook_in_plane_entries_match_direct_renderings(boxes, renderer):
    torch.manual_seed(0)
    from selfpose.perception.autoencoder import Autoencoder

    net = Autoencoder(AutoencoderConfig(roi_size=32, code_dim=16, width=8))
    grid = RotationGrid(30.0)
    book = build_codebook(boxes[0], net, grid, render_depth=0.5, renderer=renderer)
    assert book.codes.shape == (grid.size, 16)
    np.testing.assert_allclose(np.linalg.norm(book.codes, axis=1), 1.0, atol=1e-5)
    # Rotating a rendered RoI by ψ equals rendering the object turned by Rz(ψ) in the camera.
    from selfpose.geometry import make_transform
    from selfpose.perception.roi import CLEAN_LIGHTING, roi_intrinsics, roi_side

    K = roi_intrinsics(64, roi_side(boxes[0].diameter), 0.5)
    R = grid.view_rotations()[7]
    psi = np.radians(60.0)
    poses = make_transform(np.stack([R, rot_z(psi) @ R]), np.tile([0, 0, 0.5], (2, 1)))
    imgs = renderer.render_batch(boxes[0], K, 64, poses, CLEAN_LIGHTING).rgb
    rotated = rotate_in_plane(imgs[:1], psi)[0].astype(float)
    direct = imgs[1].astype(float)
    assert np.abs(rotated - direct).mean() < 4.0  # grey levels: resampling only
    # and the codebook holds exactly the code of the view it claims.
    view = 7
    idx = np.ravel_multi_index(np.unravel_index(view, grid.shape[:2]) + (2,), grid.shape)
    np.testing.assert_allclose(grid.rotations(idx), rot_z(2 * grid.step) @ R, atol=1e-12)


def test_a_pair_of_rois_gets_the_codes_it_gets_in_a_codebook_sized_batch():
    from selfpose.perception.autoencoder import Autoencoder
    from selfpose.perception.codebook import SMALL_BATCH, encode_images

    torch.manual_seed(0)
    net = Autoencoder(AutoencoderConfig(roi_size=32, code_dim=16, width=8))
    rois = np.random.default_rng(0).integers(0, 256, (64, 32, 32, 3), dtype=np.uint8)
    batch = encode_images(net, rois)  # the channels-last view of the RoIs
    pair = encode_images(net, rois[:2])  # the gate's two RoIs: a plain tensor (the faster layout there)
    assert len(rois) > SMALL_BATCH >= 2
    np.testing.assert_allclose(pair, batch[:2], atol=1e-5)


def test_corrupt_or_mismatched_checkpoints_are_refused_with_the_file_name(tmp_path, boxes, renderer):
    cfg = SegmentationTraining(steps=2, batch_size=2, width=8, stages=2, synthetic=TINY_SCENES)
    good = train_segmentation(boxes, cfg, out_dir=tmp_path / "a", progress=False, renderer=renderer)
    bad = tmp_path / "corrupt.pt"
    bad.write_bytes(good.read_bytes()[:100])
    with pytest.raises(CheckpointError, match=r"corrupt\.pt"):
        load_segmentation(bad)
    with pytest.raises(CheckpointError, match="does not exist"):
        load_segmentation(tmp_path / "missing.pt")
    with pytest.raises(CheckpointError, match="not 'autoencoder'"):
        load_autoencoder(good)
    with pytest.raises(CheckpointError, match=r"segmentation\.pt.*classes"):
        load_segmentation(good, expect_meta={"classes": ["box0", "something_else"]})
    # Resuming into a run with other settings refuses instead of silently restarting.
    with pytest.raises(CheckpointError, match=r"segmentation\.pt"):
        train_segmentation(boxes, replace(cfg, width=16), out_dir=tmp_path / "a", progress=False, renderer=renderer)


def test_precision_settings_resolve_or_fail_clearly():
    assert resolve("fp32") == "fp32" and resolve("bf16") == "bf16"
    assert resolve("auto") == ("bf16" if cpu_has_bf16() else "fp32")
    with pytest.raises(ValueError, match="precision"):
        resolve("fp16x")


def test_a_narrower_decoder_keeps_the_encoder_and_the_output_shape():
    from selfpose.perception.autoencoder import Autoencoder

    full = Autoencoder(AutoencoderConfig(roi_size=32, code_dim=16, width=8))
    narrow = Autoencoder(AutoencoderConfig(roi_size=32, code_dim=16, width=8, decoder_width=4))
    x = torch.rand(2, 3, 32, 32)
    recon, code = narrow(x)
    assert recon.shape == x.shape and code.shape == (2, 16)
    assert [p.shape for p in narrow.encoder.parameters()] == [p.shape for p in full.encoder.parameters()]
    def count(m):
        return sum(p.numel() for p in m.parameters())

    assert count(narrow.decoder) < count(full.decoder) / 3


def test_the_encoder_kernel_sets_its_convolutions_and_keeps_every_shape():
    from selfpose.perception.autoencoder import Autoencoder

    five = Autoencoder(AutoencoderConfig(roi_size=32, code_dim=16, width=8))
    three = Autoencoder(AutoencoderConfig(roi_size=32, code_dim=16, width=8, kernel=3))
    convs = [m for m in three.encoder if isinstance(m, torch.nn.Conv2d)]
    assert convs and all(m.kernel_size == (3, 3) and m.padding == (1, 1) for m in convs)
    assert all(m.kernel_size == (5, 5) for m in five.encoder if isinstance(m, torch.nn.Conv2d))
    x = torch.rand(2, 3, 32, 32)
    recon, code = three(x)
    assert recon.shape == x.shape and code.shape == (2, 16)
    assert torch.allclose(code.norm(dim=1), torch.ones(2), atol=1e-5)
    assert [p.shape for p in three.decoder.parameters()] == [p.shape for p in five.decoder.parameters()]
    # a checkpoint written before the field existed holds no kernel: it is the AAE's 5 × 5
    meta = five.cfg.to_meta()
    del meta["kernel"]
    assert AutoencoderConfig(**meta).kernel == 5
    with pytest.raises(ValueError, match="odd"):
        AutoencoderConfig(kernel=4)


def test_the_quick_profile_uses_the_three_by_three_encoder_and_the_paper_profile_the_aae_s():
    from selfpose.train.profiles import paper, quick

    assert quick().autoencoder.net.kernel == 3
    assert paper().autoencoder.net.kernel == 5
