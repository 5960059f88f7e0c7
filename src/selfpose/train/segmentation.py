"""Training the segmentation and centre-voting network on streamed synthetic scenes."""

from __future__ import annotations

from dataclasses import asdict
from functools import partial
from pathlib import Path

import numpy as np
import torch

from selfpose.data.synthetic import SceneSample, SyntheticScenes
from selfpose.objects.model import ObjectModel
from selfpose.perception.hough import centre_direction_field
from selfpose.perception.models import SEGMENTATION_KIND
from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig, halve_targets, network_input, segmentation_loss
from selfpose.precision import channels_last, resolve
from selfpose.train.loop import run_training, synthetic_provenance
from selfpose.train.profiles import SegmentationTraining
from selfpose.train.store import network_dir

KIND = SEGMENTATION_KIND
BACKGROUND_WEIGHT = 0.5  # background is most pixels; halve its weight in the cross-entropy


def segmentation_meta(models: list[ObjectModel], cfg: SegmentationTraining, seed: int) -> dict:
    """Everything the trained network depends on (its cache key and checkpoint check)."""
    return {
        "classes": [m.name for m in models],
        "model_hashes": [m.content_hash for m in models],
        "net": net_config(models, cfg).to_meta(),
        "training": {k: v for k, v in asdict(cfg).items() if k not in ("checkpoint_every", "steps", "prefetch")},
        "seed": seed,
    }


def net_config(models: list[ObjectModel], cfg: SegmentationTraining) -> SegmentationNetConfig:
    return SegmentationNetConfig(num_classes=len(models), width=cfg.width, stages=cfg.stages, use_depth=cfg.use_depth)


def batch_tensors(samples: list[SceneSample], use_depth: bool = False) -> dict[str, torch.Tensor]:
    """Stack scene samples into training tensors (network input, targets per pixel)."""
    depth = np.stack([s.depth for s in samples]) if use_depth else None
    rgb = network_input(np.stack([s.rgb for s in samples]), depth)
    labels = torch.from_numpy(np.stack([s.labels for s in samples]).astype(np.int64))
    dirs, zs = [], []
    for s in samples:
        centres = {i + 1: o.center for i, o in enumerate(s.objects)}
        dirs.append(centre_direction_field(s.instances, centres))
        z = np.zeros(s.instances.shape, np.float32)
        for i, o in enumerate(s.objects):
            z[s.instances == i + 1] = o.T_cam_obj[2, 3]
        zs.append(z)
    directions = torch.from_numpy(np.stack(dirs).astype(np.float32)).permute(0, 3, 1, 2)
    return {"rgb": rgb, "labels": labels, "directions": directions, "centre_depth": torch.from_numpy(np.stack(zs))}


def rotate_batch(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    """The batch turned by 180° in the image plane: images and maps rotated, centre directions negated.

    This is exactly what the camera would see after rolling 180° about its
    optical axis (the synthetic camera's principal point is the image centre),
    so labels, depths and the objects' appearance all stay physical. Mirroring
    instead would show mirrored textures: measured, it cost cracker_box 0.05 F1.
    """
    out = {k: v.flip(-2, -1) for k, v in batch.items()}
    out["directions"] = -out["directions"]
    return out


def _concat(a: dict[str, torch.Tensor], b: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
    return {k: torch.cat([a[k], b[k]]) for k in a}


class SceneBatches:
    """Training batch of step ``i`` from a synthetic scene stream, a pure function of ``i``.

    Without reuse, scenes ``i·batch …``; with ``reuse_rotated``, ``⌈batch/2⌉`` new
    scenes followed by step ``i − 1``'s new scenes turned by 180° (:func:`rotate_batch`).
    Only what the next step needs stays in memory.
    """

    def __init__(self, scenes: SyntheticScenes, batch_size: int, use_depth: bool, reuse_rotated: bool, half_targets: bool = False):
        self.scenes = scenes
        self.half_targets = half_targets  # targets at the network's half resolution (see halve_targets)
        self.batch_size = int(batch_size)
        self.use_depth = use_depth
        self.reuse_rotated = reuse_rotated
        self.fresh = (self.batch_size + 1) // 2 if reuse_rotated else self.batch_size
        self.cached: dict[int, dict[str, torch.Tensor]] = {}

    def __call__(self, i: int) -> dict[str, torch.Tensor]:
        batch = self._new(i)
        if self.reuse_rotated:
            turned = rotate_batch(self._new(i - 1) if i > 0 else batch)
            batch = _concat(batch, {k: v[: self.batch_size - self.fresh] for k, v in turned.items()})
        for old in [k for k in self.cached if k < i or not self.reuse_rotated]:
            del self.cached[old]
        return batch

    def _new(self, i: int) -> dict[str, torch.Tensor]:
        if i not in self.cached:
            samples = [self.scenes.sample(i * self.fresh + b, visibility=False) for b in range(self.fresh)]
            batch = batch_tensors(samples, self.use_depth)
            if self.half_targets:
                num_classes = len(self.scenes.models)
                batch["labels"], batch["directions"], batch["centre_depth"] = halve_targets(
                    batch["labels"], batch["directions"], batch["centre_depth"], num_classes
                )
            self.cached[i] = batch
        return self.cached[i]


def scene_batches(models: list[ObjectModel], cfg: SegmentationTraining, seed: int, renderer=None) -> SceneBatches:
    """The training batches of ``cfg`` (a picklable factory for :mod:`selfpose.train.prefetch`)."""
    scenes = SyntheticScenes(models, cfg.synthetic, seed=seed, renderer=renderer)
    return SceneBatches(scenes, cfg.batch_size, cfg.use_depth, cfg.reuse_rotated, cfg.half_resolution_loss)


def train_segmentation(
    models: list[ObjectModel],
    cfg: SegmentationTraining,
    *,
    seed: int = 0,
    cache_dir=None,
    out_dir: Path | None = None,
    resume: bool = True,
    progress: bool = True,
    renderer=None,
    on_step=None,
) -> Path:
    """Train (or resume, or reuse) the segmentation network of ``models``; returns the checkpoint path.

    The checkpoint is written every ``cfg.checkpoint_every`` steps and on
    interruption, with the optimizer state, so a new call continues where the
    last one stopped. Scene ``step × batch + b`` of the synthetic stream is used
    at each step, so a resumed run sees the same data as an uninterrupted one.

    With ``cfg.reuse_rotated`` each scene is used twice: as rendered, and turned
    by 180° (:func:`rotate_batch`) in the next step's batch, so each step renders
    only half its batch. Rendering is most of a step's cost on a CPU.
    """
    meta = segmentation_meta(models, cfg, seed)
    out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, KIND, meta)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    net = SegmentationNet(net_config(models, cfg))
    precision = resolve(cfg.precision)

    weights = torch.ones(len(models) + 1)
    weights[0] = BACKGROUND_WEIGHT

    def loss(batch: dict[str, torch.Tensor]) -> dict[str, torch.Tensor]:
        out = {k: v.float() for k, v in net(channels_last(batch["rgb"], precision), full_size=not cfg.half_resolution_loss).items()}
        return segmentation_loss(out, batch["labels"], batch["directions"], batch["centre_depth"], weights)

    return run_training(
        kind=KIND,
        meta=meta,
        ckpt_path=out_dir / "segmentation.pt",
        net=net,
        lr=cfg.lr,
        steps=cfg.steps,
        checkpoint_every=cfg.checkpoint_every,
        batches=partial(scene_batches, models, cfg, seed),
        loss=loss,
        title=f"segmentation ({len(models)} objects)",
        resume=resume,
        progress=progress,
        precision=precision,
        renderer=renderer,
        prefetch=cfg.prefetch,
        provenance=synthetic_provenance(seed),
        on_step=on_step,
    )
