"""Training PoseCNN's rotation head on a frozen segmentation network's features.

Every step takes a batch of images (``SceneSample``s), runs the frozen
segmentation network on them (eval mode, no gradients), and makes one RoI per
labelled object of a known class with at least ``min_pixels`` visible pixels:
its box is the bounding box of its instance mask, shifted and scaled at random
(``box_jitter``) so that the head sees boxes as loose as the Hough voting's,
then squared as inference squares them. The target is the object's rotation
as seen in its RoI, ``R_roi_obj`` (:mod:`selfpose.perception.rotation_head`),
the loss PoseCNN's: PLoss for objects without symmetry, ShapeMatch for axial
ones, and for discrete ones the symmetry group's PLoss (or ShapeMatch, as
PoseCNN, with ``symmetric_loss="shape_match"``; see
:mod:`selfpose.perception.rotation_head` for why not by default).

Two sources, one batch maker (:class:`RoiBatches`, a pure function of the step):

- :func:`train_rotation_head`: the synthetic scenes the segmentation network
  was trained on (same generator settings and seed);
- :func:`finetune_rotation_head`: any source with ``.sample(i) -> SceneSample``
  (a collected BOP dataset, :class:`~selfpose.data.collected.CollectedScenes`)
  mixed with synthetic scenes in ``real_fraction``, continuing from a parent
  head, on the features of the (fine-tuned) segmentation network it will run
  beside. Pixels labelled ``IGNORE`` change nothing here: only instance masks
  and poses are read.

Checkpoints are cached by what they were built from, including the weights of
the segmentation network whose features they read (``segmentation_weights``):
a head never runs on features it was not trained on.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, replace
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np
import torch

from selfpose.data.collected import CollectedScenes, image_refs, scenes_hash
from selfpose.data.roi_views import RoiViews
from selfpose.data.synthetic import SceneSample, SyntheticConfig, SyntheticScenes
from selfpose.objects.model import ObjectModel, Symmetry
from selfpose.objects.symmetry import symmetry_rotations
from selfpose.perception.checkpoint import load_checkpoint, load_state
from selfpose.perception.codebook import weights_hash
from selfpose.perception.models import PerceptionModels, load_segmentation
from selfpose.perception.roi import roi_rotation, roi_tensor
from selfpose.perception.rotation_head import (
    KIND,
    RotationHead,
    RotationHeadConfig,
    decoder_channels,
    load_rotation_head,
    loss_kind,
    loss_points,
    mask_box,
    padded_input,
    rotation_loss,
    square_boxes,
)
from selfpose.perception.segmentation import SegmentationNet
from selfpose.train.loop import run_training, synthetic_provenance
from selfpose.train.profiles import Profile, RotationHeadTraining
from selfpose.train.registry import ModelSet, RegistryError, get_set, register
from selfpose.train.store import network_dir

#: the synthetic scenes mixed into fine-tuning are another stream than the parent's training saw
SYNTHETIC_SEED_OFFSET = 7_919
FEATURE_CACHE_IMAGES = 256  # images of a finite source whose decoder maps are kept between steps
_NOT_TRAINING = ("steps", "checkpoint_every", "finetune_steps", "finetune_lr", "real_fraction")

Draw = Callable[[int], list[tuple[Any, Callable[[], SceneSample]]]]
"""Step index → the step's images, each as (cache key or None, a function making it): a kept image is not made again."""


def head_config(segmentation: SegmentationNet | None, num_classes: int, cfg: RotationHeadTraining) -> RotationHeadConfig:
    if cfg.features == "roi":
        return RotationHeadConfig(num_classes=num_classes, features="roi", roi_size=cfg.roi_size, render_depth=cfg.render_depth, trunk=cfg.trunk,
                                  hidden=cfg.hidden, norm=cfg.norm)
    return RotationHeadConfig(num_classes=num_classes, feature_channels=decoder_channels(segmentation, cfg.levels), pool=cfg.pool, conv=cfg.conv,
                              hidden=cfg.hidden, norm=cfg.norm)


def rotation_head_meta(models: Sequence[ObjectModel], segmentation: SegmentationNet, cfg: RotationHeadTraining, synthetic: SyntheticConfig, seed: int) -> dict:
    """Everything a head trained from scratch depends on (its cache key and checkpoint check).

    A ``"roi"`` head learns from rendered RoIs, not from the segmentation network's scenes or features: neither is part of its key.
    """
    meta = {
        "classes": [m.name for m in models],
        "model_hashes": [m.content_hash for m in models],
        "net": head_config(segmentation, len(models), cfg).to_meta(),
        "training": {k: v for k, v in asdict(cfg).items() if k not in _NOT_TRAINING},
        "seed": int(seed),
    }
    if cfg.features == "decoder":
        meta |= {"synthetic": asdict(synthetic), "segmentation_weights": weights_hash(segmentation)}
    return meta


def loss_tables(models: Sequence[ObjectModel], cfg: RotationHeadTraining) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
    """Per class: loss points (C, N, 3) m, loss kind (C,) and symmetry rotations (C, G, 3, 3), for indexing by ``label − 1``."""
    pts = [loss_points(m, cfg.loss_points) for m in models]
    n = max(len(p) for p in pts)  # one count for all classes, so that RoIs stack: smaller sets repeat cyclically
    points = torch.from_numpy(np.stack([np.resize(p, (n, 3)) for p in pts])).float()
    kinds = torch.tensor([loss_kind(m, cfg.symmetric_loss) for m in models])
    groups = [symmetry_rotations(m) if m.symmetry is Symmetry.DISCRETE else np.eye(3)[None] for m in models]
    g = max(len(x) for x in groups)  # padded with the identity (a repeated rotation changes no minimum)
    group = torch.from_numpy(np.stack([np.concatenate([x, np.repeat(np.eye(3)[None], g - len(x), 0)]) for x in groups])).float()
    return points, kinds, group


class ImageRoiBatches:
    """Training batch of step ``i`` for a ``"roi"`` head: ``per_class`` masked RoIs of every class, a pure function of ``i``.

    ``sources[c]`` is class ``c + 1``'s: a :class:`~selfpose.data.roi_views.RoiViews`
    (augmented renderings, as the auto-encoders learn from) or a
    :class:`~selfpose.train.finetune.MixedRoiBatches` (real RoIs of collected
    labels mixed with them); each gives ``(inputs, targets, R_roi_obj)``.
    ``cycle`` > 0 repeats the first ``cycle`` batches (tests).
    """

    def __init__(self, models: Sequence[ObjectModel], cfg: RotationHeadTraining, sources: Sequence[Callable[[int], tuple]], cycle: int = 0):
        self.points, self.kinds, self.groups = loss_tables(models, cfg)
        self.sources = list(sources)
        self.cycle = int(cycle)

    def __call__(self, i: int) -> dict[str, Any]:
        k = i % self.cycle if self.cycle > 0 else i
        rois, labels, R = [], [], []
        for c, source in enumerate(self.sources):
            inputs, _, rotations = source(k)
            rois.append(inputs)
            R.append(rotations)
            labels += [c + 1] * len(inputs)
        lab = torch.tensor(labels, dtype=torch.int64)
        return {"rois": roi_tensor(np.concatenate(rois)), "labels": lab, "R": torch.from_numpy(np.concatenate(R)).float(),
                "points": self.points[lab - 1], "loss_kind": self.kinds[lab - 1], "group": self.groups[lab - 1]}


class RoiBatches:
    """Training batch of step ``i``: decoder maps of the step's images and their objects' RoIs, a pure function of ``i``.

    A batch is a dict: ``features`` (list of (B, C, h, w), coarsest first),
    ``input_size`` (W', H') of the padded input, ``boxes`` (R, 4) edge pixels,
    ``image_index`` (R,), ``labels`` (R,) 1-based, ``R`` (R, 3, 3) target
    ``R_roi_obj``, ``points`` (R, N, 3) metres, ``loss_kind`` (R,) and ``group``
    (R, G, 3, 3) (:func:`~selfpose.perception.rotation_head.rotation_loss`).
    """

    def __init__(self, segmentation: SegmentationNet, models: Sequence[ObjectModel], cfg: RotationHeadTraining, draw: Draw, seed: int):
        self.net = segmentation.eval()
        self.models = list(models)
        self.classes = [m.name for m in self.models]
        self.cfg = cfg
        self.draw = draw
        self.seed = int(seed)
        self.points, self.kinds, self.groups = loss_tables(self.models, cfg)
        self.cache: dict[Any, tuple[list[torch.Tensor], tuple[int, int], list[tuple[int, np.ndarray, np.ndarray]]]] = {}

    def rois(self, sample: SceneSample) -> list[tuple[int, np.ndarray, np.ndarray]]:
        """(label, edge box (4,), R_roi_obj (3, 3)) of each object of ``sample`` a RoI is made of."""
        out = []
        for k, o in enumerate(sample.objects):
            if o.name not in self.classes:
                continue
            mask = sample.instances == k + 1
            if mask.sum() < self.cfg.min_pixels:
                continue
            u, v = o.center
            out.append((self.classes.index(o.name) + 1, mask_box(mask), roi_rotation(sample.K, u, v, o.T_cam_obj[:3, :3])))
        return out

    @torch.no_grad()
    def _prepare(self, samples: list[SceneSample]) -> list[tuple[list[torch.Tensor], tuple[int, int], list]]:
        rgb = np.stack([s.rgb for s in samples])
        depth = np.stack([s.depth for s in samples]) if self.net.cfg.use_depth else None
        x, size = padded_input(self.net, rgb, depth)
        maps = self.net.decoder_features(x)[-self.cfg.levels:]
        return [([m[b] for m in maps], size, self.rois(s)) for b, s in enumerate(samples)]

    def __call__(self, i: int) -> dict[str, Any]:
        drawn = self.draw(i)
        todo = [(j, make) for j, (key, make) in enumerate(drawn) if key is None or key not in self.cache]
        prepared: dict[int, tuple] = {}
        if todo:
            for (j, _), p in zip(todo, self._prepare([make() for _, make in todo])):
                prepared[j] = p
                key = drawn[j][0]
                if key is not None and len(self.cache) < FEATURE_CACHE_IMAGES:
                    self.cache[key] = p
        images = [prepared[j] if j in prepared else self.cache[key] for j, (key, _) in enumerate(drawn)]
        sizes = {p[1] for p in images}
        if len(sizes) != 1:
            raise ValueError(f"the images of one batch differ in size: {sorted(sizes)}")
        rng = np.random.default_rng((self.seed, int(i), 11))
        boxes, index, labels, R = [], [], [], []
        for b, (_, _, rois) in enumerate(images):
            for label, box, R_roi in rois:
                boxes.append(self._jittered(box, rng))
                index.append(b)
                labels.append(label)
                R.append(R_roi)
        lab = torch.tensor(labels, dtype=torch.int64)
        return {
            "features": [torch.stack([p[0][level] for p in images]) for level in range(self.cfg.levels)],
            "input_size": sizes.pop(),
            "boxes": torch.from_numpy(square_boxes(np.array(boxes).reshape(-1, 4))).float(),
            "image_index": torch.tensor(index, dtype=torch.int64),
            "labels": lab,
            "R": torch.from_numpy(np.array(R).reshape(-1, 3, 3)).float(),
            "points": self.points[lab - 1],
            "loss_kind": self.kinds[lab - 1],
            "group": self.groups[lab - 1],
        }

    def _jittered(self, box: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        j = self.cfg.box_jitter
        side = max(box[2] - box[0], box[3] - box[1])
        c = (box[:2] + box[2:]) / 2 + rng.normal(0, j, 2) * side
        half = (box[2:] - box[:2]) / 2 * np.exp(rng.normal(0, j))
        return np.concatenate([c - half, c + half])


def head_loss(head: RotationHead) -> Callable[[dict], dict[str, torch.Tensor]]:
    """The loss of :func:`run_training` for batches of :class:`RoiBatches`."""

    def loss(batch: dict) -> dict[str, torch.Tensor]:
        if not len(batch["labels"]):  # no usable object in the batch: a zero step
            return {"rotation": sum(p.sum() for p in head.parameters()) * 0.0}
        if "rois" in batch:
            q = head.forward_rois(batch["rois"], batch["labels"])
        else:
            q = head(batch["features"], batch["boxes"], batch["image_index"], batch["labels"], batch["input_size"])
        return {"rotation": rotation_loss(q, batch["R"], batch["points"], batch["loss_kind"], batch["group"])}

    return loss


def roi_views(head: RotationHead, model: ObjectModel, cfg: RotationHeadTraining, seed: int, renderer) -> Callable[[int], tuple]:
    """Step → ``cfg.rois_per_class`` augmented RoIs of ``model`` (inputs, clean targets, R_roi_obj) through ``head``'s RoI camera."""
    views = RoiViews(model, cfg.roi_size, cfg.render_depth, seed=seed, augmentation=cfg.augmentation, renderer=renderer, reuse_renders=True)
    if views.camera != head.roi_camera(model):
        raise ValueError(f"the training views of {model.name} are cut by another camera than the head's")
    return partial(_views_batch, views, cfg.rois_per_class)


def _views_batch(views: RoiViews, n: int, i: int) -> tuple:
    return views.batch(i, n)


def synthetic_draw(scenes: SyntheticScenes, batch_size: int, count: int = 0) -> Draw:
    """Scenes ``i·batch …`` of the stream (modulo ``count`` when > 0, and then kept)."""

    def draw(i: int) -> list[tuple[Any, Callable[[], SceneSample]]]:
        idx = [i * batch_size + b for b in range(batch_size)]
        if count > 0:
            idx = [k % count for k in idx]
        return [(("synthetic", k) if count > 0 else None, partial(scenes.sample, k, visibility=False)) for k in idx]

    return draw


def mixed_draw(real, synthetic: SyntheticScenes, batch_size: int, real_fraction: float, seed: int) -> Draw:
    """``round(real_fraction · batch)`` images of ``real`` (any ``.sample(i)`` source with a length) drawn by ``(seed, i)``, the rest synthetic."""
    n_real = min(batch_size, max(1, round(real_fraction * batch_size))) if real_fraction > 0 else 0
    n_syn = batch_size - n_real
    count = len(real)

    def draw(i: int) -> list[tuple[Any, Callable[[], SceneSample]]]:
        rng = np.random.default_rng((seed, int(i), 13))
        picks = rng.choice(count, n_real, replace=count < n_real) if n_real else []
        out: list[tuple[Any, Callable[[], SceneSample]]] = [(("real", int(k)), partial(real.sample, int(k))) for k in picks]
        return out + [(None, partial(synthetic.sample, i * n_syn + b, visibility=False)) for b in range(n_syn)]

    return draw


def train_rotation_head(
    segmentation: SegmentationNet,
    models: Sequence[ObjectModel],
    cfg: RotationHeadTraining,
    *,
    synthetic: SyntheticConfig | None,
    seed: int = 0,
    cache_dir=None,
    out_dir: Path | None = None,
    resume: bool = True,
    progress: bool = True,
    renderer=None,
) -> Path:
    """Train (or resume, or reuse) the head of ``models`` (class i + 1 is ``models[i]``); returns the checkpoint.

    A ``"decoder"`` head learns on ``segmentation``'s features of the synthetic
    scenes of ``synthetic`` and ``seed`` (the segmentation network's own, so
    that it learns on the images the features were made for); a ``"roi"`` head
    on ``cfg.rois_per_class`` augmented RoIs of every object per step, rendered
    as the auto-encoders' training views are (:class:`~selfpose.data.roi_views.RoiViews`;
    ``segmentation`` and ``synthetic`` are then unused and may be None).
    """
    meta = rotation_head_meta(models, segmentation, cfg, synthetic, seed)
    out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, KIND, meta)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    head = RotationHead(head_config(segmentation, len(models), cfg))

    def batches(renderer):
        if cfg.features == "roi":
            return ImageRoiBatches(models, cfg, [roi_views(head, m, cfg, seed, renderer) for m in models], cycle=cfg.scenes)
        scenes = SyntheticScenes(models, synthetic, seed=seed, renderer=renderer)
        return RoiBatches(segmentation, models, cfg, synthetic_draw(scenes, cfg.batch_size, cfg.scenes), seed)

    return run_training(
        kind=KIND, meta=meta, ckpt_path=out_dir / "rotation_head.pt", net=head, lr=cfg.lr, steps=cfg.steps,
        checkpoint_every=cfg.checkpoint_every, batches=batches, loss=head_loss(head),
        title=f"rotation head ({len(models)} objects)", resume=resume, progress=progress, renderer=renderer,
        provenance=synthetic_provenance(seed),
    )


def _parent_head(parent: Path, models: Sequence[ObjectModel]) -> tuple[Any, RotationHead]:
    """The checkpoint and head of ``parent``; ValueError unless it regresses ``models``' classes."""
    ckpt = load_checkpoint(parent, KIND)
    if ckpt.meta.get("classes") != [m.name for m in models]:
        raise ValueError(f"{parent} regresses rotations of {ckpt.meta.get('classes')}, not of {[m.name for m in models]}")
    head = RotationHead(RotationHeadConfig(**ckpt.meta["net"]))
    load_state(head, ckpt, parent)
    return ckpt, head


def finetune_rotation_head(
    parent: Path,
    segmentation: SegmentationNet,
    models: Sequence[ObjectModel],
    cfg: RotationHeadTraining,
    real,
    data: dict,
    *,
    synthetic: SyntheticConfig,
    seed: int = 0,
    cache_dir=None,
    out_dir: Path | None = None,
    progress: bool = True,
    renderer=None,
) -> Path:
    """Continue the head checkpoint ``parent`` on ``real`` images mixed with synthetic ones; returns the new checkpoint.

    ``real`` is any source with ``len()`` and ``.sample(i) -> SceneSample`` at
    the network's input size (a :class:`~selfpose.data.collected.CollectedScenes`);
    ``data`` records what it is (``{"kind": "collected", "hash": …, …}``: its
    ``hash`` keys the cache). ``segmentation`` is the network the new head will
    run beside (the fine-tuned one, if it was fine-tuned too): the head learns
    on its features, whatever features the parent learned on.
    """
    ckpt, head = _parent_head(parent, models)
    parent_hash = weights_hash(head)
    settings = {"steps": cfg.finetune_steps, "lr": cfg.finetune_lr, "real_fraction": cfg.real_fraction}
    meta = {**ckpt.meta, "segmentation_weights": weights_hash(segmentation),
            "finetune": {"parent": parent_hash, "data": data.get("hash"), "settings": settings, "seed": int(seed)}}
    out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, f"{KIND}-finetuned", meta)
    out_dir.mkdir(parents=True, exist_ok=True)
    if not len(real):
        raise ValueError("no collected images to fine-tune the rotation head on")

    def batches(renderer) -> RoiBatches:
        scenes = SyntheticScenes(models, synthetic, seed=seed + SYNTHETIC_SEED_OFFSET, renderer=renderer)
        return RoiBatches(segmentation, models, cfg, mixed_draw(real, scenes, cfg.batch_size, cfg.real_fraction, seed), seed)

    torch.manual_seed(seed)
    return run_training(
        kind=KIND, meta=meta, ckpt_path=out_dir / "rotation_head.pt", net=head, lr=cfg.finetune_lr, steps=cfg.finetune_steps,
        checkpoint_every=cfg.checkpoint_every, batches=batches, loss=head_loss(head),
        title=f"fine-tune rotation head ({len(real)} real images)", progress=progress, renderer=renderer,
        provenance={"parent": parent_hash, "data": {**data, "real_fraction": cfg.real_fraction, "synthetic_seed": seed + SYNTHETIC_SEED_OFFSET}},
    )


def finetune_roi_head(
    parent: Path,
    models: Sequence[ObjectModel],
    cfg: RotationHeadTraining,
    scenes: Sequence[Path],
    *,
    min_visible: float = 0.3,
    jitter: float = 0.15,
    seed: int = 0,
    cache_dir=None,
    out_dir: Path | None = None,
    progress: bool = True,
    renderer=None,
) -> Path:
    """Continue the ``"roi"`` head ``parent`` on the RoIs of the collected labels in ``scenes`` mixed with rendered ones; returns the new checkpoint.

    Every label of an object at least ``min_visible`` visible is cut as
    inference cuts it (:func:`~selfpose.train.finetune.real_rois`, the
    auto-encoders' real RoIs), ``cfg.real_fraction`` of each class's RoIs per
    step are real (brightness jittered by ±``jitter``), the rest rendered from
    another stream than the parent's. A class without a usable label learns from
    rendered RoIs only.
    """
    from selfpose.render.renderer import Renderer
    from selfpose.train.finetune import MixedRoiBatches, real_rois

    ckpt, head = _parent_head(parent, models)
    if head.cfg.features != "roi":
        raise ValueError(f"{parent} pools decoder maps; fine-tune it with finetune_rotation_head")
    scenes = [Path(p) for p in scenes]
    if not scenes:
        raise ValueError("no collected scenes to fine-tune the rotation head on")
    parent_hash = weights_hash(head)
    data = {"kind": "collected", "scenes": [str(p) for p in scenes], "hash": scenes_hash(scenes), "images": len(image_refs(scenes))}
    settings = {"steps": cfg.finetune_steps, "lr": cfg.finetune_lr, "real_fraction": cfg.real_fraction, "min_visible": min_visible, "jitter": jitter}
    meta = {**ckpt.meta, "finetune": {"parent": parent_hash, "data": data["hash"], "settings": settings, "seed": int(seed)}}
    out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, f"{KIND}-finetuned", meta)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "rotation_head.pt"

    def batches(renderer):
        sources = []
        for m in models:
            views = RoiViews(m, cfg.roi_size, cfg.render_depth, seed=seed + SYNTHETIC_SEED_OFFSET, augmentation=cfg.augmentation, renderer=renderer, reuse_renders=True)
            real = real_rois(m, head.roi_camera(m), scenes, views, min_visible)
            sources.append(MixedRoiBatches(views, real, cfg.rois_per_class, cfg.real_fraction, jitter, seed))
        return ImageRoiBatches(models, cfg, sources)

    own = renderer is None
    renderer = renderer or Renderer()
    try:
        torch.manual_seed(seed)
        return run_training(
            kind=KIND, meta=meta, ckpt_path=ckpt_path, net=head, lr=cfg.finetune_lr, steps=cfg.finetune_steps,
            checkpoint_every=cfg.checkpoint_every, batches=batches, loss=head_loss(head),
            title=f"fine-tune rotation head ({data['images']} real images)", progress=progress, renderer=renderer,
            provenance={"parent": parent_hash, "data": {**data, "real_fraction": cfg.real_fraction, "synthetic_seed": seed + SYNTHETIC_SEED_OFFSET}},
        )
    finally:
        if own:
            renderer.release()


# -- a model set's head ---------------------------------------------------------------------------

def set_rotation_head(model_set: ModelSet, profile: Profile, models: Mapping[str, ObjectModel], *, cache_dir=None, progress: bool = True, renderer=None) -> ModelSet:
    """``model_set`` with its PoseCNN rotation head, made where it has none yet (then re-registered with it).

    A set trained on synthetic images only gets a head trained from scratch on
    the profile's synthetic scenes; a fine-tuned set gets its parent's head
    (made first, the same way, if missing) fine-tuned on the set's collected
    scenes beside the set's own segmentation network, so that the pose figure's
    "% real data" axis holds for PoseCNN too. ``models`` maps the set's object
    names to their models. Each head is cached, so a second call returns at once.
    """
    if model_set.profile != profile.name:
        raise RegistryError(f"model set {model_set.name!r} belongs to the {model_set.profile} profile, not {profile.name}")
    if model_set.rotation_head and Path(model_set.rotation_head).is_file():
        return model_set
    segmentation, meta = load_segmentation(model_set.segmentation)
    order = [models[c] for c in meta["classes"]]
    cfg = profile.rotation_head_training
    common = {"cache_dir": cache_dir, "progress": progress, "renderer": renderer}
    if model_set.parent is None:
        path = train_rotation_head(segmentation, order, cfg, synthetic=profile.segmentation.synthetic, seed=profile.seed, **common)
    else:
        scenes = [Path(p) for p in model_set.data.get("scenes", [])]
        if model_set.data.get("kind") != "collected" or not scenes:
            raise RegistryError(f"model set {model_set.name!r} records no collected scenes to fine-tune its parent's rotation head on")
        parent = set_rotation_head(get_set(model_set.parent, cache_dir), profile, models, **common)
        if load_checkpoint(parent.rotation_head, KIND).meta["net"].get("features", "decoder") == "roi":
            path = finetune_roi_head(Path(parent.rotation_head), order, cfg, scenes, min_visible=profile.finetune.min_visible,
                                     jitter=profile.finetune.real_jitter, seed=profile.seed, **common)
        else:
            syn = meta["training"]["synthetic"]
            real = CollectedScenes(scenes, list(meta["classes"]), (int(syn["width"]), int(syn["height"])))
            data = {"kind": "collected", "scenes": [str(p) for p in scenes], "hash": scenes_hash(scenes), "images": len(real)}
            path = finetune_rotation_head(Path(parent.rotation_head), segmentation, order, cfg, real, data,
                                          synthetic=profile.segmentation.synthetic, seed=profile.seed, **common)
    return register(replace(model_set, rotation_head=str(path), steps={**model_set.steps, "rotation head": cfg.steps if model_set.parent is None else cfg.finetune_steps}), cache_dir)


def load_set_rotation_head(model_set: ModelSet, perception: PerceptionModels) -> RotationHead:
    """The rotation head of ``model_set`` beside its loaded networks ``perception``; RegistryError if it has none (:func:`set_rotation_head`)."""
    if not model_set.rotation_head:
        raise RegistryError(f"model set {model_set.name!r} has no rotation head yet")
    head, _ = load_rotation_head(model_set.rotation_head, perception.segmentation, perception.classes)
    return head
