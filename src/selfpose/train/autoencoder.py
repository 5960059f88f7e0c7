"""Training one object's augmented auto-encoder on rendered RoI pairs."""

from __future__ import annotations

import math
from dataclasses import asdict
from pathlib import Path

import numpy as np
import torch

from selfpose.data.roi_views import RoiViews
from selfpose.objects.model import ObjectModel
from selfpose.perception.autoencoder import Autoencoder, AutoencoderConfig, bootstrapped_l2
from selfpose.train.checkpoint import Checkpoint, CheckpointError, load_checkpoint, load_state, save_checkpoint
from selfpose.train.log import TrainingLog
from selfpose.train.profiles import AutoencoderTraining
from selfpose.train.store import network_dir

KIND = "autoencoder"


def autoencoder_meta(model: ObjectModel, cfg: AutoencoderTraining, seed: int) -> dict:
    return {
        "object": model.name,
        "model_hash": model.content_hash,
        "net": cfg.net.to_meta(),
        "render_depth": cfg.render_depth,
        "training": {k: v for k, v in asdict(cfg).items() if k not in ("checkpoint_every", "net", "steps")},
        "seed": seed,
    }


def _tensor(images: np.ndarray) -> torch.Tensor:
    return torch.from_numpy(images).permute(0, 3, 1, 2).float().div(255.0)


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
) -> Path:
    """Train (or resume, or reuse) ``model``'s auto-encoder; returns the checkpoint path."""
    from tqdm import tqdm

    meta = autoencoder_meta(model, cfg, seed)
    out_dir = Path(out_dir) if out_dir is not None else network_dir(cache_dir, f"{KIND}-{model.name}", meta)
    out_dir.mkdir(parents=True, exist_ok=True)
    ckpt_path = out_dir / "autoencoder.pt"
    torch.manual_seed(seed)
    net = Autoencoder(cfg.net)
    opt = torch.optim.Adam(net.parameters(), lr=cfg.lr)
    step = 0
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path, KIND, expect_meta=meta)
        load_state(net, ckpt, ckpt_path)
        if ckpt.optimizer is not None:
            opt.load_state_dict(ckpt.optimizer)
        step = ckpt.step
    if step >= cfg.steps:
        return ckpt_path
    log = TrainingLog(out_dir / "autoencoder_log.jsonl", resume_from_step=step)
    views = RoiViews(model, cfg.net.roi_size, cfg.render_depth, seed=seed, renderer=renderer)

    def save() -> None:
        save_checkpoint(ckpt_path, Checkpoint(KIND, meta, net.state_dict(), opt.state_dict(), step))

    net.train()
    bar = tqdm(total=cfg.steps, initial=step, desc=f"train auto-encoder {model.name}", unit="step", disable=not progress)
    try:
        while step < cfg.steps:
            for group in opt.param_groups:
                group["lr"] = cfg.lr * 0.5 * (1 + math.cos(math.pi * step / cfg.steps))
            inputs, target, _ = views.batch(step, cfg.batch_size)
            recon, _ = net(_tensor(inputs))
            loss = bootstrapped_l2(recon, _tensor(target))
            opt.zero_grad(set_to_none=True)
            loss.backward()
            opt.step()
            step += 1
            if step % 10 == 0 or step == cfg.steps:
                log.log(step, reconstruction=loss.item())
            bar.update(1)
            bar.set_postfix(loss=f"{loss.item():.4f}")
            if step % cfg.checkpoint_every == 0:
                save()
    except KeyboardInterrupt:
        save()
        raise
    finally:
        bar.close()
    save()
    log.plot(out_dir / "autoencoder_loss.png", title=f"auto-encoder {model.name}")
    return ckpt_path


def load_autoencoder(path: str | Path, expect_meta: dict | None = None) -> tuple[Autoencoder, dict]:
    """The trained auto-encoder in eval mode and its metadata; CheckpointError names the file on mismatch."""
    ckpt = load_checkpoint(path, KIND, expect_meta=expect_meta)
    try:
        net = Autoencoder(AutoencoderConfig(**ckpt.meta["net"]))
    except (KeyError, TypeError, ValueError) as e:
        raise CheckpointError(f"checkpoint {path} has no usable network settings ({e})") from e
    load_state(net, ckpt, path)
    net.eval()
    return net, ckpt.meta
