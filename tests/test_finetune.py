"""Self-supervised fine-tuning on a small collected dataset: targets from self-made labels, lower loss, provenance, registry."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch

from selfpose.data.bop import dataset_scenes
from selfpose.data.bop_writer import BopWriter
from selfpose.data.collected import IGNORE, CollectedScenes, scenes_hash, select_scenes
from selfpose.data.synthetic import SyntheticConfig
from selfpose.geometry import intrinsics, make_transform
from selfpose.objects.catalog import Catalog
from selfpose.perception.autoencoder import AutoencoderConfig
from selfpose.perception.checkpoint import load_checkpoint
from selfpose.perception.models import load_autoencoder, load_segmentation
from selfpose.perception.segmentation import segmentation_loss
from selfpose.rotations import rot_x
from selfpose.train.autoencoder import train_autoencoder
from selfpose.train.finetune import MixedRoiBatches, finetune_autoencoder, finetune_perception, real_rois
from selfpose.train.profiles import AutoencoderTraining, FinetuneSettings, Profile, SegmentationTraining
from selfpose.train.registry import ModelSet, get_set, list_sets, register
from selfpose.train.segmentation import batch_tensors, train_segmentation

# networks trained in the test: `make test-isa` runs these again on a second CPU code path
pytestmark = pytest.mark.trains_networks

W, H = 160, 120
K = intrinsics(150.0, 150.0, 79.5, 59.5)
NAMES = ("foam_brick", "cracker_box")
TABLE_M = 0.45  # the camera looks straight down from this height: the table top (base z = 0) is at this depth
T_BASE_CAM = np.array([[1.0, 0, 0, 0], [0, -1.0, 0, 0], [0, 0, -1.0, TABLE_M], [0, 0, 0, 1.0]])
TINY_SCENES = SyntheticConfig(width=64, height=48, objects_per_scene=(1, 2), distractors_per_scene=(0, 1), camera_distance=(0.35, 0.5), pool_size=4)
SEG = SegmentationTraining(steps=4, batch_size=4, width=8, stages=2, checkpoint_every=100, precision="fp32", prefetch=False, synthetic=TINY_SCENES)
AE = AutoencoderTraining(steps=4, batch_size=8, net=AutoencoderConfig(roi_size=32, code_dim=16, width=8), checkpoint_every=100, precision="fp32")
FT = FinetuneSettings(segmentation_steps=60, autoencoder_steps=30, real_fraction=0.5, segmentation_lr=2e-3, autoencoder_lr=2e-3, min_visible=0.0)


def _label_poses(k: int) -> list[tuple[str, np.ndarray]]:
    """Objects standing in front of the camera; turned a little differently in each image."""
    R = rot_x(np.pi) @ rot_x(0.2 * k)
    return [("foam_brick", make_transform(R, [-0.05, 0.0, 0.40])), ("cracker_box", make_transform(R, [0.06, 0.01, 0.36]))]


@pytest.fixture(scope="module")
def models(cache):
    catalog = Catalog(cache)
    return {n: catalog.get(n) for n in NAMES}


@pytest.fixture(scope="module")
def root(tmp_path_factory, models, renderer):
    """A collected dataset of 2 scenes, 4 images: table at TABLE_M, a patch without depth, a patch of something unlabelled."""
    root = tmp_path_factory.mktemp("finetune") / "ds"
    with BopWriter(root, models, renderer=renderer) as writer:
        for s in range(2):
            with writer.begin_scene() as scene:
                for i in range(2):
                    labels = _label_poses(2 * s + i)
                    out = renderer.render(K, (W, H), [(models[n], T) for n, T in labels])
                    depth = np.where(out.depth > 0, out.depth, TABLE_M).astype(np.float32)
                    depth[:10, :10] = 0.0  # no measurement, nothing standing near: the void past the table
                    depth[-10:, -10:] = TABLE_M - 0.1  # 10 cm above the table, no label: not background
                    depth[-14:-10, -10:] = 0.0  # a dropout at its edge
                    scene.add_image(out.rgb, depth, K, T_BASE_CAM, labels)
    return root


@pytest.fixture(scope="module")
def parents(tmp_path_factory, models, renderer):
    folder = tmp_path_factory.mktemp("parents")
    order = [models[n] for n in NAMES]
    seg = train_segmentation(order, SEG, out_dir=folder / "seg", progress=False, renderer=renderer)
    aes = {n: train_autoencoder(models[n], AE, out_dir=folder / n, progress=False, renderer=renderer) for n in NAMES}
    return seg, aes


def test_collected_images_carry_classes_centres_and_ignored_pixels(root):
    scenes = dataset_scenes(root)
    data = CollectedScenes(scenes, list(NAMES), (W // 2, H // 2))
    assert len(data) == 4
    s = data.sample(0)
    assert s.rgb.shape == (H // 2, W // 2, 3) and s.labels.shape == (H // 2, W // 2)
    assert {o.name for o in s.objects} == set(NAMES)
    for o in s.objects:
        cls = list(NAMES).index(o.name) + 1
        assert (s.labels == cls).sum() > 20
        u, v = o.center  # the centre in the small image's pixels
        assert 0 <= u < W // 2 and 0 <= v < H // 2
        assert s.labels[int(round(v)), int(round(u))] in (cls, 0, IGNORE) and s.instances.max() == 2
    assert (s.labels[:4, :4] == 0).all()  # no depth, nothing unexplained stands near: background
    assert (s.labels[-4:, -4:] == IGNORE).all()  # above the table, no label: ignored
    assert (s.labels[-7:-5, -4:] == IGNORE).all()  # no depth beside it: ignored, not background
    near = CollectedScenes(scenes, list(NAMES), (W // 2, H // 2), void_margin_px=2 * W).sample(0)
    assert (near.labels[:4, :4] == IGNORE).all()  # within the margin of the unlabelled patch: ignored
    assert (s.labels[20:24, 0:4] == 0).all()  # table: background
    assert np.allclose(s.K[0, 0], K[0, 0] / 2)


def test_scene_selection_is_nested_and_hashed(root):
    all_scenes = select_scenes(root, 1.0)
    half = select_scenes(root, 0.5)
    assert len(all_scenes) == 2 and len(half) == 1 and set(half) <= set(all_scenes)
    assert scenes_hash(half) != scenes_hash(all_scenes) and scenes_hash(all_scenes) == scenes_hash(list(reversed(all_scenes)))
    with pytest.raises(ValueError):
        select_scenes(root, 0.0)


def _segmentation_loss_on_real(ckpt, scenes) -> float:
    net, meta = load_segmentation(ckpt)
    data = CollectedScenes(scenes, meta["classes"], (TINY_SCENES.width, TINY_SCENES.height))
    batch = batch_tensors([data.sample(i) for i in range(len(data))], use_depth=True)
    with torch.no_grad():
        return float(segmentation_loss(net(batch["rgb"]), batch["labels"], batch["directions"], batch["centre_depth"])["total"])


def _registered_parent(parents, cache, monkeypatch) -> tuple[ModelSet, Profile]:
    """The tiny synthetic networks registered as ``tiny-synthetic`` in the cache ``cache``, and their profile."""
    monkeypatch.setenv("SELFPOSE_CACHE", str(cache))
    seg, aes = parents
    parent = register(ModelSet(name="tiny-synthetic", profile="tiny", segmentation=str(seg), autoencoders={n: str(p) for n, p in aes.items()}, codebook_step_deg=30.0))
    return parent, Profile(name="tiny", objects=NAMES, segmentation=SEG, autoencoder=AE, finetune=FT)


def test_finetuning_lowers_the_loss_on_collected_data_and_records_provenance(root, models, parents, renderer, tmp_path, monkeypatch):
    seg, _ = parents
    parent, profile = _registered_parent(parents, tmp_path / "cache", monkeypatch)
    scenes = dataset_scenes(root)
    before = _segmentation_loss_on_real(seg, scenes)

    child = finetune_perception(parent, profile, models, scenes, "tiny-r1", progress=False, renderer=renderer)

    assert _segmentation_loss_on_real(child.segmentation, scenes) < 0.8 * before
    # the registry records what made it; the newest set of the profile is the child
    assert [s.name for s in list_sets(profile="tiny")] == ["tiny-r1", "tiny-synthetic"]
    entry = get_set("tiny-r1")
    assert entry.parent == "tiny-synthetic" and entry.data["hash"] == scenes_hash(scenes) and entry.data["images"] == 4
    assert entry.steps["segmentation"] == FT.segmentation_steps and entry.data["real_rois"] == {"foam_brick": 4, "cracker_box": 4}
    # the checkpoints hold the same provenance and load back into the same networks
    ckpt = load_checkpoint(entry.segmentation, "segmentation")
    assert ckpt.provenance["data"]["hash"] == scenes_hash(scenes) and ckpt.provenance["parent"] == ckpt.meta["finetune"]["parent"]
    net, _ = load_segmentation(entry.segmentation)
    assert all(torch.equal(a, ckpt.model[k]) for k, a in net.state_dict().items())
    ae, meta = load_autoencoder(entry.autoencoders["cracker_box"])
    assert meta["provenance"]["data"]["kind"] == "collected" and ae.cfg.roi_size == AE.net.roi_size
    # fine-tuning again with the same data and settings returns the same files at once
    again = finetune_perception(parent, profile, models, scenes, "tiny-r1b", progress=False, renderer=renderer)
    assert again.segmentation == child.segmentation and again.autoencoders == child.autoencoders
    # the segmentation network alone (an experiment that scores segmentation only): the same network, the parent's auto-encoders
    seg_only = finetune_perception(parent, profile, models, scenes, "tiny-r1-seg", progress=False, renderer=renderer, autoencoders=False)
    assert seg_only.segmentation == child.segmentation and seg_only.autoencoders == parent.autoencoders != child.autoencoders
    assert seg_only.steps == {"segmentation": FT.segmentation_steps, **{f"autoencoder {n}": 0 for n in parent.autoencoders}}
    assert seg_only.data["real_rois"] == dict.fromkeys(parent.autoencoders, 0) and seg_only.settings["autoencoders"] == "the parent's"


def test_a_set_fine_tuned_beside_another_finds_its_network_trained_when_its_own_call_comes(root, models, parents, renderer, tmp_path, monkeypatch):
    import selfpose.train.finetune as finetune

    parent, profile = _registered_parent(parents, tmp_path / "cache", monkeypatch)
    scenes = dataset_scenes(root)
    other = scenes[:1]  # another set's data: another segmentation network
    beside = finetune.finetune_jobs(parent, profile, models, other, autoencoders=False)
    assert [j.title for j in beside] == ["fine-tune segmentation"]

    child = finetune_perception(parent, profile, models, scenes, "tiny-r1", progress=False, renderer=renderer, beside=beside)
    assert set(child.autoencoders) == set(NAMES) and child.autoencoders != parent.autoencoders  # the child's own results, not the beside job's

    def no_training(*args, **kwargs):
        raise AssertionError("trained again")

    monkeypatch.setattr(finetune, "mixed_scene_batches", no_training)  # made only where a step is left to train
    seg_only = finetune_perception(parent, profile, models, other, "tiny-r1-one-scene", progress=False, renderer=renderer, autoencoders=False)
    assert seg_only.segmentation != child.segmentation
    assert load_checkpoint(seg_only.segmentation, "segmentation").step == FT.segmentation_steps


def test_autoencoder_finetuning_lowers_the_reconstruction_error_of_real_rois(root, models, parents, renderer, tmp_path):
    from selfpose.data.roi_views import RoiViews
    from selfpose.perception.autoencoder import bootstrapped_l2
    from selfpose.perception.roi import roi_tensor

    _, aes = parents
    scenes = dataset_scenes(root)
    views = RoiViews(models["cracker_box"], AE.net.roi_size, AE.render_depth, renderer=renderer)
    pairs = real_rois(models["cracker_box"], views.camera, scenes, views, 0.0)
    assert len(pairs) == 4 and pairs.inputs.shape == (4, 32, 32, 3) and pairs.inputs.any()
    batch = MixedRoiBatches(views, pairs, batch_size=8, real_fraction=0.5, jitter=0.1, seed=0)(3)
    assert batch[0].shape == (8, 32, 32, 3) and batch[2].shape == (8, 3, 3)

    def error(path) -> float:
        net, _ = load_autoencoder(path)
        with torch.no_grad():
            return float(bootstrapped_l2(net(roi_tensor(pairs.inputs))[0], roi_tensor(pairs.targets)))

    tuned, used = finetune_autoencoder(aes["cracker_box"], models["cracker_box"], AE, replace(FT, autoencoder_steps=40), scenes,
                                       out_dir=tmp_path / "ae", progress=False, renderer=renderer)
    assert used == 4 and error(tuned) < error(aes["cracker_box"])


@pytest.mark.parametrize("features", ["roi", "decoder"])
def test_posecnn_heads_follow_their_sets_trained_on_synthetic_then_fine_tuned_beside_the_new_segmentation(features, root, models, parents, renderer, tmp_path, monkeypatch):
    from selfpose.perception.codebook import weights_hash
    from selfpose.perception.rotation_head import load_rotation_head
    from selfpose.train.profiles import RotationHeadTraining
    from selfpose.train.rotation_head import set_rotation_head

    monkeypatch.setenv("SELFPOSE_CACHE", str(tmp_path / "cache"))
    seg, aes = parents
    head_cfg = RotationHeadTraining(features=features, steps=3, batch_size=2, levels=2, pool=3, conv=8, hidden=16, min_pixels=10, checkpoint_every=100,
                                    finetune_steps=4, roi_size=32, trunk=(8, 16, 16), rois_per_class=2)
    profile = Profile(name="tiny", objects=NAMES, segmentation=SEG, autoencoder=AE, finetune=FT, rotation_head_training=head_cfg)
    parent = register(ModelSet(name="tiny-synthetic", profile="tiny", segmentation=str(seg), autoencoders={n: str(p) for n, p in aes.items()}, codebook_step_deg=30.0))
    scenes = dataset_scenes(root)
    child = finetune_perception(parent, profile, models, scenes, "tiny-r1", progress=False, renderer=renderer)
    assert child.rotation_head is None  # its parent had none

    # asked for the child's head: the parent's is trained on synthetic images first, then fine-tuned beside the child's segmentation
    child = set_rotation_head(child, profile, models, progress=False, renderer=renderer)
    parent = get_set("tiny-synthetic")
    assert parent.rotation_head and get_set("tiny-r1").rotation_head == child.rotation_head
    child_seg, _ = load_segmentation(child.segmentation)
    parent_seg, _ = load_segmentation(parent.segmentation)
    parent_head, _ = load_rotation_head(parent.rotation_head, parent_seg, list(NAMES))
    head, meta = load_rotation_head(child.rotation_head, child_seg, list(NAMES))
    if features == "decoder":  # it reads the child's segmentation network's maps
        assert meta["segmentation_weights"] == weights_hash(child_seg) != weights_hash(parent_seg)
    else:
        assert "segmentation_weights" not in meta and meta["net"]["features"] == "roi"
    assert meta["provenance"]["parent"] == weights_hash(parent_head) and meta["provenance"]["data"]["hash"] == scenes_hash(scenes)
    assert child.steps["rotation head"] == head_cfg.finetune_steps and parent.steps["rotation head"] == head_cfg.steps
    assert set_rotation_head(child, profile, models, progress=False, renderer=renderer) == child  # made once

    # a parent with a head passes it on: fine-tuning makes the child's head with the other networks
    again = finetune_perception(parent, profile, models, scenes, "tiny-r1b", progress=False, renderer=renderer)
    assert again.rotation_head == child.rotation_head and again.segmentation == child.segmentation
    with pytest.raises(Exception, match="belongs to the tiny profile"):
        set_rotation_head(child, replace(profile, name="other"), models, progress=False, renderer=renderer)


def test_an_added_object_joins_a_set_by_auto_encoder_only_and_its_networks_estimate_it(root, models, parents, renderer, tmp_path, monkeypatch, cache):
    """`objects add`'s library call: the newest set again, with the new object unsegmented; loaded, the set knows it; fine-tuned, it stays so."""
    from selfpose.perception.models import PerceptionModels
    from selfpose.train.perception import add_object, load_set, resolve_set

    monkeypatch.setenv("SELFPOSE_CACHE", str(tmp_path / "cache"))
    seg, aes = parents
    parent = register(ModelSet(name="tiny-synthetic", profile="tiny", segmentation=str(seg), autoencoders={n: str(p) for n, p in aes.items()}, codebook_step_deg=30.0))
    profile = Profile(name="tiny", objects=NAMES, segmentation=SEG, autoencoder=AE, finetune=FT)
    catalog = Catalog(cache)
    mug = catalog.get("mug")

    added = add_object(parent, mug, profile, progress=False, renderer=renderer)

    assert added.name == "tiny-synthetic+mug" and added.parent == "tiny-synthetic" and added.data["kind"] == "added"
    assert added.segmented == list(NAMES) and added.unsegmented == ["mug"] and added.segmentation == parent.segmentation
    assert resolve_set(profile, None, catalog).name == added.name  # the newest: estimate and collect take it by default
    p = load_set(added, catalog, renderer=renderer)
    assert p.classes == list(NAMES) and p.objects == [*NAMES, "mug"] and p.label("mug") == PerceptionModels.UNSEGMENTED
    assert p.codebooks["mug"].codes.shape[0] == p.codebooks["foam_brick"].codes.shape[0]  # on the set's grid
    assert add_object(added, mug, profile, progress=False, renderer=renderer).name == added.name  # imported again: the same set, made again
    with pytest.raises(ValueError, match="already segments"):
        add_object(parent, models["foam_brick"], profile, progress=False, renderer=renderer)
    child = finetune_perception(added, profile, {**models, "mug": mug}, dataset_scenes(root), "tiny-r1", progress=False, renderer=renderer)
    assert child.unsegmented == ["mug"] and child.segmented == list(NAMES) and child.parent == added.name


def test_learning_an_added_object_gives_the_segmentation_its_class_from_the_parents_weights(root, models, renderer, tmp_path, monkeypatch):
    """`selfpose learn`'s training: the box known by auto-encoder only gets a class; the brick's weights start where they were; lineage recorded."""
    from selfpose.perception.models import PerceptionModels
    from selfpose.train.finetune import learn_object
    from selfpose.train.perception import load_set

    monkeypatch.setenv("SELFPOSE_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "nets"
    seg = train_segmentation([models["foam_brick"]], SEG, out_dir=folder / "seg", progress=False, renderer=renderer)  # the brick only
    aes = {n: str(train_autoencoder(models[n], AE, out_dir=folder / n, progress=False, renderer=renderer)) for n in NAMES}
    parent = register(ModelSet(name="tiny-synthetic+cracker_box", profile="tiny", segmentation=str(seg), autoencoders=aes, codebook_step_deg=30.0,
                               unsegmented=["cracker_box"], data={"kind": "added", "object": "cracker_box"}))
    profile = Profile(name="tiny", objects=("foam_brick",), segmentation=SEG, autoencoder=AE, finetune=FT)
    scenes = dataset_scenes(root)
    # the box wears a look learned from the labels (a plain import would): the new set records it, and loading it puts it on
    catalog = Catalog()
    look_id = catalog.add_look("cracker_box", np.tile(np.uint8([200, 180, 20]), (len(models["cracker_box"].vertices), 1)), {"labels": 4})
    worn = {**models, "cracker_box": catalog.get("cracker_box", look=look_id)}

    learned = learn_object(parent, profile, worn, scenes, "tiny-learned", "cracker_box", progress=False, renderer=renderer, look=(look_id, {"labels": 4}))

    assert learned.parent == parent.name and learned.unsegmented == [] and learned.segmented == list(NAMES)
    assert learned.looks == {"cracker_box": look_id} and learned.data["look"] == {"id": look_id, "labels": 4} and get_set("tiny-learned").looks == learned.looks
    assert learned.data["kind"] == "learned" and learned.data["object"] == "cracker_box" and learned.data["real_rois"] == {"cracker_box": 4}
    assert learned.autoencoders["foam_brick"] == aes["foam_brick"] and learned.autoencoders["cracker_box"] != aes["cracker_box"]
    net, meta = load_segmentation(learned.segmentation)
    assert meta["classes"] == list(NAMES) and meta["added_classes"] == ["cracker_box"] and net.cfg.num_classes == 2
    p = load_set(learned, Catalog(), renderer=renderer)
    assert p.classes == list(NAMES) and p.label("cracker_box") == 2 and p.unsegmented == [] and PerceptionModels.UNSEGMENTED not in (p.label(n) for n in NAMES)
    assert p.models["cracker_box"].content_hash == worn["cracker_box"].content_hash and p.models["foam_brick"].content_hash == models["foam_brick"].content_hash
    # the new class is learned from the collected labels: the box's pixels of the real images are called the box more often than before
    data = CollectedScenes(scenes, list(NAMES), (TINY_SCENES.width, TINY_SCENES.height))
    batch = batch_tensors([data.sample(i) for i in range(len(data))], use_depth=True)
    with torch.no_grad():
        called = net(batch["rgb"])["logits"].argmax(1)
    box = batch["labels"] == 2
    share = float((called[box] == 2).float().mean())
    assert share > 0.3, f"{share:.2f} of the box's pixels called the box"
    with pytest.raises(ValueError, match="auto-encoder only"):
        learn_object(learned, profile, models, scenes, "again", "cracker_box", progress=False, renderer=renderer)


def test_learning_replays_the_scenes_the_parent_learnt_from(root, models, renderer, tmp_path, monkeypatch):
    """The known objects keep their real look: the fine-tuned grandparent's scenes (through the added object's set) are replayed, and recorded."""
    from selfpose.train.finetune import learn_object
    from selfpose.train.registry import segmentation_scenes

    monkeypatch.setenv("SELFPOSE_CACHE", str(tmp_path / "cache"))
    folder = tmp_path / "nets"
    seg = train_segmentation([models["foam_brick"]], SEG, out_dir=folder / "seg", progress=False, renderer=renderer)
    aes = {n: str(train_autoencoder(models[n], AE, out_dir=folder / n, progress=False, renderer=renderer)) for n in NAMES}
    old, new = dataset_scenes(root)
    gone = tmp_path / "deleted_run" / "000000"
    register(ModelSet(name="tiny-r1", profile="tiny", segmentation=str(seg), autoencoders={"foam_brick": aes["foam_brick"]}, codebook_step_deg=30.0,
                      data={"kind": "collected", "scenes": [str(old), str(gone)]}))
    parent = register(ModelSet(name="tiny-r1+cracker_box", profile="tiny", segmentation=str(seg), autoencoders=aes, codebook_step_deg=30.0, parent="tiny-r1",
                               unsegmented=["cracker_box"], data={"kind": "added", "object": "cracker_box"}))
    assert segmentation_scenes(parent.name) == [old]  # the added set segments with its parent's network; a deleted scene is left out
    profile = Profile(name="tiny", objects=("foam_brick",), segmentation=SEG, autoencoder=AE, finetune=replace(FT, autoencoder_steps=2))

    learned = learn_object(parent, profile, models, [new], "tiny-learned", "cracker_box", progress=False, renderer=renderer)
    assert learned.data["scenes"] == [str(new)] and learned.data["replayed"] == [str(old)] and learned.data["replay_share"] == 0.5
    meta = load_checkpoint(learned.segmentation, "segmentation").meta
    assert meta["finetune"]["settings"]["replay"] == scenes_hash([old])
    assert segmentation_scenes("tiny-learned") == [old, new]  # a set learnt from it replays both
    alone = learn_object(parent, profile, models, [new], "tiny-alone", "cracker_box", progress=False, renderer=renderer, replay_share=0.0)
    assert alone.data["replayed"] == [] and alone.segmentation != learned.segmentation


def test_a_replayed_batch_draws_its_share_of_real_images_from_the_old_scenes(monkeypatch):
    import selfpose.train.finetune as ft

    class Pool:
        def __init__(self, tag, n):
            self.tag, self.n = tag, n

        def __len__(self):
            return self.n

        def sample(self, k, visibility=True):
            return (self.tag, k)

    monkeypatch.setattr(ft, "batch_tensors", lambda items, use_depth: items)
    batches = ft.MixedSceneBatches(Pool("synthetic", 100), Pool("new", 3), batch_size=8, real_fraction=0.5, use_depth=True, seed=0,
                                   replay=Pool("old", 50), replay_share=0.5)
    for i in range(5):
        tags = [t for t, _ in batches(i)]
        assert tags.count("new") == 2 and tags.count("old") == 2 and tags.count("synthetic") == 4
    most = ft.MixedSceneBatches(Pool("synthetic", 100), Pool("new", 3), batch_size=8, real_fraction=0.5, use_depth=True, seed=0,
                                replay=Pool("old", 50), replay_share=0.9)
    assert [t for t, _ in most(0)].count("new") == 1  # the new scenes keep at least one image per batch
    plain = ft.MixedSceneBatches(Pool("synthetic", 100), Pool("new", 3), batch_size=8, real_fraction=0.5, use_depth=True, seed=0)
    assert [t for t, _ in plain(0)].count("new") == 4


def test_a_class_added_to_the_head_leaves_the_other_outputs_as_they_were():
    from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig, with_added_classes

    torch.manual_seed(0)
    net = SegmentationNet(SegmentationNetConfig(num_classes=2, width=4, stages=2, use_depth=True)).eval()
    wider = with_added_classes(net, 1).eval()
    x = torch.rand(1, 4, 32, 48)
    with torch.no_grad():
        a, b = net(x), wider(x)
    assert wider.cfg.num_classes == 3 and b["logits"].shape[1] == 4
    assert torch.allclose(a["logits"], b["logits"][:, :3]) and torch.allclose(a["direction"], b["direction"]) and torch.allclose(a["depth"], b["depth"])
    assert (b["logits"][:, 3] < b["logits"][:, 1:3].max(1).values).all()  # nothing is called the new class before it is taught
    with pytest.raises(ValueError):
        with_added_classes(net, 0)
