"""Self-supervised fine-tuning (paper III-E): the networks learn from the frames the robot labelled itself.

Each network continues from its parent's weights through the shared training
loop (:func:`selfpose.train.loop.run_training`), on batches that mix collected
and synthetic data in a settable ratio (``FinetuneSettings.real_fraction``), so
that a few hundred real images do not make it forget what synthetic data taught:

- the segmentation network: whole collected images
  (:class:`~selfpose.data.collected.CollectedScenes`) with class maps, centre
  directions and depths from the self-made labels; pixels no label explains and
  the depth cannot place are skipped by the losses (the void past the table,
  without depth and far from anything standing, is background);
- each auto-encoder: the real RoI at the labelled pose, cut and masked as the
  particle filter cuts it, against the clean rendering at that pose (what its
  codebook holds). A new codebook follows from the new weights when loaded.

A fine-tuned checkpoint is cached by its parent's weights, the data's content
hash and the settings, like every network, so an interrupted fine-tuning resumes
and a repeated one returns at once. :func:`finetune_perception` fine-tunes a
whole registered model set and registers the result.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, dataclass
from functools import partial
from pathlib import Path

import numpy as np
import torch

from selfpose.data.bop import read_image, read_mask
from selfpose.data.collected import CollectedScenes, image_refs, label_records, scenes_hash
from selfpose.data.roi_views import RoiViews
from selfpose.data.synthetic import SyntheticScenes
from selfpose.objects.model import ObjectModel
from selfpose.perception.autoencoder import Autoencoder, AutoencoderConfig, bootstrapped_l2
from selfpose.perception.checkpoint import load_checkpoint, load_state
from selfpose.perception.codebook import weights_hash
from selfpose.perception.models import AUTOENCODER_KIND, SEGMENTATION_KIND, autoencoder_codebook
from selfpose.perception.roi import RoiCamera, roi_rotation, roi_tensor
from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig, segmentation_loss, with_added_classes
from selfpose.precision import channels_last, resolve
from selfpose.train.loop import run_training
from selfpose.train.profiles import AutoencoderTraining, FinetuneSettings, Profile, SegmentationTraining
from selfpose.train.registry import ModelSet, register, segmentation_scenes
from selfpose.train.segmentation import BACKGROUND_WEIGHT, batch_tensors
from selfpose.train.side_by_side import TrainJob, train_side_by_side
from selfpose.train.store import network_dir

#: the synthetic stream of fine-tuning is another one than the parent's training saw
SYNTHETIC_SEED_OFFSET = 7_919


def _collected_provenance(parent_hash: str, scenes: list[Path], images: int, settings: FinetuneSettings, seed: int) -> dict:
    return {
        "parent": parent_hash,
        "data": {"kind": "collected", "scenes": [str(s) for s in scenes], "hash": scenes_hash(scenes), "images": images,
                 "real_fraction": settings.real_fraction, "synthetic_seed": seed + SYNTHETIC_SEED_OFFSET},
    }


def _finetune_meta(parent_meta: dict, parent_hash: str, scenes: list[Path], settings: dict, seed: int) -> dict:
    """The parent's metadata (so the network loads as its parent does) plus what fine-tuning added."""
    return {**parent_meta, "finetune": {"parent": parent_hash, "data": scenes_hash(scenes), "settings": settings, "seed": seed}}


# -- the segmentation network ------------------------------------------------------------------

class MixedSceneBatches:
    """Batch ``i``: ``n_real`` collected images drawn by ``(seed, i)``, the rest synthetic scenes of the stream.

    With ``replay`` (the scenes an earlier set was fine-tuned on), ``n_replay`` of
    the collected images come from it, the others from ``real``: a class added
    for a new object is learnt without the known objects forgetting their real look.
    """

    def __init__(self, synthetic: SyntheticScenes, real: CollectedScenes, batch_size: int, real_fraction: float, use_depth: bool, seed: int,
                 replay: CollectedScenes | None = None, replay_share: float = 0.5):
        self.synthetic, self.real, self.replay = synthetic, real, replay
        self.batch_size = int(batch_size)
        self.n_real = min(self.batch_size, max(1, round(real_fraction * self.batch_size))) if real_fraction > 0 else 0
        self.n_replay = min(self.n_real - 1, round(replay_share * self.n_real)) if replay is not None and len(replay) and self.n_real > 1 else 0
        self.use_depth = use_depth
        self.seed = int(seed)

    def __call__(self, i: int) -> dict[str, torch.Tensor]:
        rng = np.random.default_rng((self.seed, int(i)))
        real = [self.real.sample(int(k)) for k in _draw(rng, len(self.real), self.n_real - self.n_replay)]
        if self.n_replay:
            real += [self.replay.sample(int(k)) for k in _draw(rng, len(self.replay), self.n_replay)]
        n_syn = self.batch_size - self.n_real
        synthetic = [self.synthetic.sample(i * n_syn + b, visibility=False) for b in range(n_syn)]
        return batch_tensors(real + synthetic, self.use_depth)


def _draw(rng: np.random.Generator, n: int, k: int) -> np.ndarray:
    return rng.choice(n, k, replace=n < k)


def mixed_scene_batches(models: list[ObjectModel], cfg: SegmentationTraining, settings: FinetuneSettings, scenes: list[Path], seed: int, renderer=None,
                        replay: list[Path] | None = None, replay_share: float = 0.5) -> MixedSceneBatches:
    """The fine-tuning batches (a picklable factory for :mod:`selfpose.train.prefetch`)."""
    synthetic = SyntheticScenes(models, cfg.synthetic, seed=seed + SYNTHETIC_SEED_OFFSET, renderer=renderer)
    size, names = (cfg.synthetic.width, cfg.synthetic.height), [m.name for m in models]
    real = CollectedScenes(scenes, names, size, void_margin_px=settings.void_margin_px)
    old = CollectedScenes(replay, names, size, void_margin_px=settings.void_margin_px) if replay else None
    return MixedSceneBatches(synthetic, real, cfg.batch_size, settings.real_fraction, cfg.use_depth, seed, replay=old, replay_share=replay_share)


def finetune_segmentation(parent: Path, models: list[ObjectModel], cfg: SegmentationTraining, settings: FinetuneSettings, scenes: list[Path], *,
                          seed: int = 0, cache_dir=None, out_dir: Path | None = None, progress: bool = True, renderer=None,
                          replay: list[Path] | None = None, replay_share: float = 0.5, on_step=None) -> Path:
    """Fine-tune the segmentation checkpoint ``parent`` on collected ``scenes`` mixed with synthetic ones; returns the new checkpoint.

    ``models`` are the parent's classes, in order, or those followed by new ones: the
    network then gets a class for each (:func:`with_added_classes`, every other weight
    the parent's) and learns them from the scenes' labels and synthetic images of them.
    ``replay``: scenes the parent learnt from, a share ``replay_share`` of each batch's
    collected images (:class:`MixedSceneBatches`).
    """
    replay = list(replay or [])
    ckpt = load_checkpoint(parent, SEGMENTATION_KIND)
    net = SegmentationNet(SegmentationNetConfig(**ckpt.meta["net"]))
    load_state(net, ckpt, parent)
    names, classes = [m.name for m in models], list(ckpt.meta.get("classes", []))
    if names[: len(classes)] != classes:
        raise ValueError(f"{parent} segments {classes}; the classes to fine-tune, {names}, must begin with them")
    parent_hash = weights_hash(net)
    parent_meta = {**ckpt.meta, "model_hashes": [m.content_hash for m in models[: len(classes)]]}  # a look learned since: the models it learns from now
    if len(names) > len(classes):
        net = with_added_classes(net, len(names) - len(classes))
        parent_meta = {**ckpt.meta, "classes": names, "model_hashes": [m.content_hash for m in models], "net": net.cfg.to_meta(),
                       "added_classes": names[len(classes):]}
    own = {k: v for k, v in asdict(settings).items() if not k.startswith("autoencoder")}
    replayed = {"scenes": [str(s) for s in replay], "hash": scenes_hash(replay), "images": len(image_refs(replay)), "share": replay_share} if replay else None
    if replayed:
        own = {**own, "replay": replayed["hash"], "replay_share": replay_share}
    meta = _finetune_meta(parent_meta, parent_hash, scenes, own, seed)
    out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, f"{SEGMENTATION_KIND}-finetuned", meta)
    out_dir.mkdir(parents=True, exist_ok=True)
    precision = resolve(cfg.precision)
    weights = torch.ones(len(models) + 1)
    weights[0] = BACKGROUND_WEIGHT

    def loss(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = {k: v.float() for k, v in net(channels_last(batch["rgb"], precision)).items()}
        return segmentation_loss(out, batch["labels"], batch["directions"], batch["centre_depth"], weights)

    provenance = _collected_provenance(parent_hash, list(scenes), len(image_refs(scenes)), settings, seed)
    if replayed:
        provenance["data"]["replay"] = replayed
    torch.manual_seed(seed)
    return run_training(
        kind=SEGMENTATION_KIND, meta=meta, ckpt_path=out_dir / "segmentation.pt", net=net, lr=settings.segmentation_lr,
        steps=settings.segmentation_steps, checkpoint_every=cfg.checkpoint_every,
        batches=partial(mixed_scene_batches, models, cfg, settings, list(scenes), seed, replay=replay, replay_share=replay_share), loss=loss,
        title=f"fine-tune segmentation ({len(image_refs(scenes))} real images" + (f", {replayed['images']} replayed)" if replayed else ")"),
        progress=progress, precision=precision,
        renderer=renderer, prefetch=cfg.prefetch, provenance=provenance, on_step=on_step,
    )


# -- the auto-encoders -------------------------------------------------------------------------

@dataclass
class RealRois:
    """One object's collected labels as auto-encoder pairs: masked real RoIs and clean renderings, (N, S, S, 3) uint8."""

    inputs: np.ndarray
    targets: np.ndarray
    rotations: np.ndarray  # (N, 3, 3) R_roi_obj

    def __len__(self) -> int:
        return len(self.inputs)


def real_rois(model: ObjectModel, camera: RoiCamera, scenes: list[Path], views: RoiViews, min_visible: float) -> RealRois:
    """Every label of ``model`` at least ``min_visible`` visible, cut as inference cuts it, with its target rendering."""
    inputs, rotations = [], []
    images: dict[tuple[Path, int], tuple] = {}
    for rec in label_records(scenes, model.name):
        if rec.visib_fract < min_visible:
            continue
        key = (rec.scene, rec.image_id)
        if key not in images:
            images = {key: read_image(rec.scene, rec.image_id)}  # labels come image by image: keep one
        rgb, _, K = images[key]
        u, v, z = K @ rec.T_cam_obj[:3, 3]
        u, v = u / z, v / z
        mask = read_mask(rec.scene, rec.image_id, rec.index, visible=True)
        inputs.append(camera.crop(rgb, K, u, v, float(rec.T_cam_obj[2, 3]), mask=mask))
        rotations.append(roi_rotation(K, u, v, rec.T_cam_obj[:3, :3]))
    s = camera.size
    if not inputs:
        return RealRois(np.zeros((0, s, s, 3), np.uint8), np.zeros((0, s, s, 3), np.uint8), np.zeros((0, 3, 3)))
    R = np.stack(rotations)
    targets = np.concatenate([views.clean(R[k:k + 256]) for k in range(0, len(R), 256)])
    return RealRois(np.stack(inputs), targets, R)


class MixedRoiBatches:
    """Batch ``i``: ``n_real`` real pairs (brightness-jittered) drawn by ``(seed, i)``, the rest synthetic pairs."""

    def __init__(self, views: RoiViews, real: RealRois, batch_size: int, real_fraction: float, jitter: float, seed: int):
        self.views, self.real = views, real
        self.batch_size = int(batch_size)
        self.n_real = min(self.batch_size, max(1, round(real_fraction * self.batch_size))) if real_fraction > 0 and len(real) else 0
        self.jitter = float(jitter)
        self.seed = int(seed)

    def __call__(self, i: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        rng = np.random.default_rng((self.seed, int(i), 2))
        k = rng.choice(len(self.real), self.n_real, replace=len(self.real) < self.n_real) if self.n_real else np.zeros(0, int)
        gain = rng.uniform(1 - self.jitter, 1 + self.jitter, (len(k), 1, 1, 1))
        real_in = np.clip(self.real.inputs[k].astype(np.float32) * gain, 0, 255).astype(np.uint8)
        syn_in, syn_target, syn_R = self.views.batch(i, self.batch_size - self.n_real)
        return (np.concatenate([real_in, syn_in]), np.concatenate([self.real.targets[k], syn_target]),
                np.concatenate([self.real.rotations[k], syn_R]))


def finetune_autoencoder(parent: Path, model: ObjectModel, cfg: AutoencoderTraining, settings: FinetuneSettings, scenes: list[Path], *,
                         seed: int = 0, cache_dir=None, out_dir: Path | None = None, progress: bool = True, renderer=None,
                         on_step=None) -> tuple[Path, int]:
    """Fine-tune ``model``'s auto-encoder ``parent`` on its collected labels; returns (checkpoint, real pairs used).

    With no usable label of the object the parent is returned unchanged (0 pairs).
    """
    from selfpose.render.renderer import Renderer

    ckpt = load_checkpoint(parent, AUTOENCODER_KIND)
    net_cfg = AutoencoderConfig(**ckpt.meta["net"])
    net = Autoencoder(net_cfg)
    load_state(net, ckpt, parent)
    render_depth = float(ckpt.meta["render_depth"])
    own_renderer = renderer is None
    renderer = renderer or Renderer()
    try:
        views = RoiViews(model, net_cfg.roi_size, render_depth, seed=seed + SYNTHETIC_SEED_OFFSET, augmentation=cfg.augmentation,
                         renderer=renderer, reuse_renders=cfg.reuse_renders)
        usable = sum(1 for rec in label_records(scenes, model.name) if rec.visib_fract >= settings.min_visible)
        if not usable:
            return Path(parent), 0
        parent_hash = weights_hash(net)
        own = {k: v for k, v in asdict(settings).items() if not k.startswith("segmentation")}
        meta = _finetune_meta({**ckpt.meta, "model_hash": model.content_hash}, parent_hash, scenes, own, seed)  # the look it now learns from
        out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, f"{AUTOENCODER_KIND}-{model.name}-finetuned", meta)
        out_dir.mkdir(parents=True, exist_ok=True)
        ckpt_path = out_dir / "autoencoder.pt"
        if ckpt_path.is_file() and load_checkpoint(ckpt_path, AUTOENCODER_KIND, expect_meta=meta).step >= settings.autoencoder_steps:
            return ckpt_path, usable  # done before: no need to cut the RoIs again
        real = real_rois(model, views.camera, list(scenes), views, settings.min_visible)
        precision = resolve(cfg.precision)

        def loss(batch) -> dict[str, torch.Tensor]:
            inputs, target, _ = batch
            recon, _ = net(channels_last(roi_tensor(inputs), precision))
            return {"reconstruction": bootstrapped_l2(recon.float(), roi_tensor(target))}

        batches = MixedRoiBatches(views, real, cfg.batch_size, settings.real_fraction, settings.real_jitter, seed)
        torch.manual_seed(seed)
        path = run_training(
            kind=AUTOENCODER_KIND, meta=meta, ckpt_path=ckpt_path, net=net, lr=settings.autoencoder_lr,
            steps=settings.autoencoder_steps, checkpoint_every=cfg.checkpoint_every, batches=lambda _renderer: batches, loss=loss,
            title=f"fine-tune auto-encoder {model.name} ({len(real)} real RoIs)", progress=progress, precision=precision, renderer=renderer,
            provenance=_collected_provenance(parent_hash, list(scenes), len(image_refs(scenes)), settings, seed), on_step=on_step,
        )
        return path, len(real)
    finally:
        if own_renderer:
            renderer.release()


# -- a whole model set ---------------------------------------------------------------------------

def finetune_perception(parent: ModelSet, profile: Profile, models: dict[str, ObjectModel], scenes: list[Path], name: str, *,
                        settings: FinetuneSettings | None = None, seed: int | None = None, cache_dir=None, progress: bool = True,
                        renderer=None, workers: int | None = 1, autoencoders: bool = True, beside: Sequence[TrainJob] = (),
                        experiment: str | None = None) -> ModelSet:
    """Fine-tune every network of ``parent`` on collected ``scenes`` and register the result as ``name``.

    PoseCNN's rotation head is fine-tuned too where ``parent`` has one, beside the new segmentation network.
    ``workers`` > 1 (None: one per core) fine-tunes the networks side by side (:mod:`selfpose.train.side_by_side`),
    each new auto-encoder's codebook built in its worker; 1: one after another here.
    ``autoencoders=False`` fine-tunes the segmentation network alone and keeps the parent's
    auto-encoders (and so its codebooks), recorded with 0 steps: for an experiment that
    scores segmentation only (Table I's per-frame ablation).
    ``beside``: other trainings (:func:`finetune_jobs` of another set, say) run in the same pool after
    this set's segmentation network, so that their networks are cached when their own call comes; their
    results are not read here.
    ``experiment``: what the set is for where an experiment asks for it (:attr:`ModelSet.experiment`: no
    command takes it for the newest set by default).
    """
    if not scenes:
        raise ValueError("no collected scenes to fine-tune on")
    settings = settings or profile.finetune
    seed = profile.seed if seed is None else seed
    classes = list(load_checkpoint(parent.segmentation, SEGMENTATION_KIND).meta["classes"])
    jobs = finetune_jobs(parent, profile, models, scenes, settings=settings, seed=seed, cache_dir=cache_dir, autoencoders=autoencoders)
    beside = list(beside)
    seg, *done = train_side_by_side([jobs[0], *beside, *jobs[1:]], workers=workers, progress=progress, renderer=renderer, title="fine-tune perception")
    done = done[len(beside):]
    if not autoencoders:
        done = [(path, 0) for path in parent.autoencoders.values()]  # the parent's, not fine-tuned
    aes = {obj: path for obj, (path, _) in zip(parent.autoencoders, done)}
    pairs = {obj: n for obj, (_, n) in zip(parent.autoencoders, done)}
    images = len(image_refs(scenes))
    entry = register(ModelSet(
        name=name, profile=parent.profile, segmentation=str(seg), autoencoders={k: str(v) for k, v in aes.items()},
        codebook_step_deg=parent.codebook_step_deg, parent=parent.name, unsegmented=[n for n in parent.autoencoders if n not in classes], looks=dict(parent.looks),
        data={"kind": "collected", "scenes": [str(s) for s in scenes], "hash": scenes_hash(scenes), "images": images, "real_rois": pairs},
        settings={"finetune": asdict(settings), "seed": seed, **({} if autoencoders else {"autoencoders": "the parent's"})},
        steps={"segmentation": settings.segmentation_steps, **{f"autoencoder {k}": (settings.autoencoder_steps if pairs[k] else 0) for k in aes}},
        experiment=experiment,
    ), cache_dir)
    if parent.rotation_head:  # PoseCNN's head follows the segmentation network it reads
        from selfpose.train.rotation_head import set_rotation_head

        entry = set_rotation_head(entry, profile, models, cache_dir=cache_dir, progress=progress, renderer=renderer)
    return entry


def finetune_jobs(parent: ModelSet, profile: Profile, models: dict[str, ObjectModel], scenes: list[Path], *, settings: FinetuneSettings | None = None,
                  seed: int | None = None, cache_dir=None, autoencoders: bool = True) -> list[TrainJob]:
    """The trainings :func:`finetune_perception` runs for ``parent`` on ``scenes``: its segmentation network first, then (``autoencoders``) one per object."""
    settings = settings or profile.finetune
    seed = profile.seed if seed is None else seed
    classes = list(load_checkpoint(parent.segmentation, SEGMENTATION_KIND).meta["classes"])
    jobs = [TrainJob("fine-tune segmentation", settings.segmentation_steps,
                     partial(_segmentation_job, Path(parent.segmentation), [models[n] for n in classes], profile.segmentation, settings, list(scenes), seed, cache_dir))]
    return jobs + [TrainJob(f"fine-tune auto-encoder {obj}", settings.autoencoder_steps,
                            partial(_autoencoder_job, Path(path), models[obj], profile.autoencoder, settings, list(scenes), seed, cache_dir, parent.codebook_step_deg))
                   for obj, path in parent.autoencoders.items() if autoencoders]


def _segmentation_job(parent: Path, models, cfg, settings, scenes, seed, cache_dir, *, renderer, progress, on_step) -> Path:
    return finetune_segmentation(parent, models, cfg, settings, scenes, seed=seed, cache_dir=cache_dir, progress=progress, renderer=renderer, on_step=on_step)


def _autoencoder_job(parent: Path, model, cfg, settings, scenes, seed, cache_dir, step_deg: float, *, renderer, progress, on_step) -> tuple[Path, int]:
    """The fine-tuned auto-encoder, then its codebook (cached: loading the set finds it), while this process holds the network."""
    path, pairs = finetune_autoencoder(parent, model, cfg, settings, scenes, seed=seed, cache_dir=cache_dir, progress=progress, renderer=renderer, on_step=on_step)
    autoencoder_codebook(model, path, step_deg, cache_dir=cache_dir, renderer=renderer, progress=progress)
    return path, pairs


def learn_object(parent: ModelSet, profile: Profile, models: dict[str, ObjectModel], scenes: list[Path], name: str, new: str, *,
                 settings: FinetuneSettings | None = None, seed: int | None = None, cache_dir=None, progress: bool = True, renderer=None,
                 replay_share: float = 0.5, look: tuple[str, dict] | None = None) -> ModelSet:
    """``selfpose learn``'s training: ``parent``'s segmentation fine-tuned with a class added for ``new``, ``new``'s auto-encoder on its real RoIs.

    ``new`` is one of ``parent``'s objects known by auto-encoder only; the other
    auto-encoders stay the parent's (each object has its own network: learning one
    cannot change another's). The scenes the parent's segmentation was fine-tuned on
    (:func:`~selfpose.train.registry.segmentation_scenes`) make ``replay_share`` of
    each batch's collected images, so that the known objects keep their real look
    (0: the new scenes alone). ``look``: (id, about) of the catalog look learned for
    ``new`` from the same scenes (:mod:`selfpose.train.look`), which ``models[new]``
    then wears; the set records it. Registered as ``name`` with ``parent`` as its parent.
    """
    if new not in parent.unsegmented:
        raise ValueError(f"model set {parent.name} has no object {new!r} known by auto-encoder only (its unsegmented: {', '.join(parent.unsegmented) or 'none'})")
    if not scenes:
        raise ValueError("no collected scenes to learn from")
    settings = settings or profile.finetune
    seed = profile.seed if seed is None else seed
    classes = list(load_checkpoint(parent.segmentation, SEGMENTATION_KIND).meta["classes"])
    replay = segmentation_scenes(parent.name, cache_dir) if replay_share > 0 else []
    seg = finetune_segmentation(Path(parent.segmentation), [models[n] for n in [*classes, new]], profile.segmentation, settings, scenes,
                                seed=seed, cache_dir=cache_dir, progress=progress, renderer=renderer, replay=replay, replay_share=replay_share)
    ae, pairs = finetune_autoencoder(Path(parent.autoencoders[new]), models[new], profile.autoencoder, settings, scenes, seed=seed,
                                     cache_dir=cache_dir, progress=progress, renderer=renderer)
    images = len(image_refs(scenes))
    entry = register(ModelSet(
        name=name, profile=parent.profile, segmentation=str(seg), autoencoders={**parent.autoencoders, new: str(ae)},
        codebook_step_deg=parent.codebook_step_deg, parent=parent.name, unsegmented=[n for n in parent.unsegmented if n != new],
        looks={**parent.looks, **({new: look[0]} if look else {})},
        data={"kind": "learned", "object": new, "scenes": [str(s) for s in scenes], "hash": scenes_hash(scenes), "images": images, "real_rois": {new: pairs},
              "replayed": [str(s) for s in replay], "replay_share": replay_share if replay else 0.0, **({"look": {"id": look[0], **look[1]}} if look else {})},
        settings={"finetune": asdict(settings), "seed": seed},
        steps={**parent.steps, "segmentation": settings.segmentation_steps, f"autoencoder {new}": settings.autoencoder_steps if pairs else 0},
    ), cache_dir)
    return entry  # no PoseCNN head: the baseline's head reads a segmentation network of the parent's classes
