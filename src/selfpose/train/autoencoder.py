"""Training one object's augmented auto-encoder on rendered RoI pairs."""

from __future__ import annotations

from dataclasses import asdict
from functools import partial
from pathlib import Path

import numpy as np
import torch

from selfpose.data.roi_views import RoiViews
from selfpose.objects.model import ObjectModel
from selfpose.perception.autoencoder import Autoencoder, bootstrapped_l2
from selfpose.perception.models import AUTOENCODER_KIND
from selfpose.perception.roi import roi_tensor
from selfpose.precision import channels_last, resolve
from selfpose.train.loop import run_training, synthetic_provenance
from selfpose.train.profiles import AutoencoderTraining
from selfpose.train.store import network_dir

KIND = AUTOENCODER_KIND


def autoencoder_meta(model: ObjectModel, cfg: AutoencoderTraining, seed: int) -> dict:
    return {
        "object": model.name,
        "model_hash": model.content_hash,
        "net": cfg.net.to_meta(),
        "render_depth": cfg.render_depth,
        "training": {k: v for k, v in asdict(cfg).items() if k not in ("checkpoint_every", "net", "steps", "prefetch")},
        "seed": seed,
    }


def roi_batches(model: ObjectModel, cfg: AutoencoderTraining, seed: int, renderer=None):
    """``step -> (inputs, targets, rotations)`` of ``cfg`` (a picklable factory for :mod:`selfpose.train.prefetch`)."""
    views = RoiViews(model, cfg.net.roi_size, cfg.render_depth, seed=seed, augmentation=cfg.augmentation, renderer=renderer, reuse_renders=cfg.reuse_renders)
    return partial(views.batch, n=cfg.batch_size)


def train_autoencoder(
    model: ObjectModel,
    cfg: AutoencoderTraining,
    *,
    seed: int = 0,
    cache_dir=None,
    out_dir: Path | None = None,
    resume: bool = True,
    progress: bool = True,
    renderer=None,
    on_step=None,
) -> Path:
    """Train (or resume, or reuse) ``model``'s auto-encoder; returns the checkpoint path (``on_step``: see :func:`~selfpose.train.loop.run_training`)."""
    meta = autoencoder_meta(model, cfg, seed)
    out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, f"{KIND}-{model.name}", meta)
    out_dir.mkdir(parents=True, exist_ok=True)
    torch.manual_seed(seed)
    net = Autoencoder(cfg.net)
    precision = resolve(cfg.precision)

    def loss(batch: tuple[np.ndarray, np.ndarray, np.ndarray]) -> dict[str, torch.Tensor]:
        inputs, target, _ = batch
        recon, _ = net(channels_last(roi_tensor(inputs), precision))
        return {"reconstruction": bootstrapped_l2(recon.float(), roi_tensor(target))}

    return run_training(
        kind=KIND,
        meta=meta,
        ckpt_path=out_dir / "autoencoder.pt",
        net=net,
        lr=cfg.lr,
        steps=cfg.steps,
        checkpoint_every=cfg.checkpoint_every,
        batches=partial(roi_batches, model, cfg, seed),
        loss=loss,
        title=f"auto-encoder {model.name}",
        resume=resume,
        progress=progress,
        precision=precision,
        renderer=renderer,
        prefetch=cfg.prefetch,
        provenance=synthetic_provenance(seed),
        on_step=on_step,
    )
