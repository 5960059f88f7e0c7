"""The training loop shared by every network: resume, cosine learning rate, logs, checkpoints.

A run is identified by its checkpoint file and metadata. ``run_training``
loads a matching checkpoint (refusing one with other settings), continues from
its step, writes the checkpoint every ``checkpoint_every`` steps and when
interrupted, and draws the loss curves at the end.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from pathlib import Path
from typing import Any

import torch

from selfpose.perception.checkpoint import Checkpoint, load_checkpoint, load_state, save_checkpoint
from selfpose.precision import autocast
from selfpose.train.log import TrainingLog
from selfpose.train.prefetch import Prefetcher, SourceFactory


def synthetic_provenance(seed: int) -> dict:
    """Provenance of a network trained from scratch on the synthetic data of ``seed``."""
    return {"parent": None, "data": {"kind": "synthetic", "seed": int(seed)}}


LossFunction = Callable[[Any], dict[str, torch.Tensor]]
"""Given one batch, compute its losses; the first entry is the one minimised."""


def run_training(
    *,
    kind: str,
    meta: dict,
    ckpt_path: Path,
    net: torch.nn.Module,
    lr: float,
    steps: int,
    checkpoint_every: int,
    batches: SourceFactory,
    loss: LossFunction,
    title: str,
    resume: bool = True,
    progress: bool = True,
    precision: str = "fp32",
    renderer=None,
    prefetch: bool = False,
    provenance: dict | None = None,
    on_step: Callable[[int], None] | None = None,
) -> Path:
    """Train ``net`` to ``steps`` steps with Adam; returns ``ckpt_path``.

    ``batches`` (:mod:`selfpose.train.prefetch`) is called only when there is
    training left to do: in this process with ``renderer``, or, with
    ``prefetch``, in a worker process that makes the next batches while a step
    trains (same batches, less idle CPU). ``loss`` turns a batch into losses.
    ``precision`` is a resolved :mod:`selfpose.precision` (``"bf16"`` runs
    each step under autocast with the network in channels-last order; losses
    come back in float32). ``provenance`` (parent weights, data) is recorded in
    the checkpoint (:mod:`selfpose.perception.checkpoint`). The loss log is ``<kind>_log.jsonl`` and the curves
    ``<kind>_loss.png`` beside the checkpoint. ``on_step(step)`` is told the steps done every 10 steps and at the end
    (a job's progress in another process, :mod:`selfpose.train.side_by_side`).
    """
    from tqdm import tqdm

    opt = torch.optim.Adam(net.parameters(), lr=lr)
    step = 0
    if resume and ckpt_path.exists():
        ckpt = load_checkpoint(ckpt_path, kind, expect_meta=meta)
        load_state(net, ckpt, ckpt_path)
        if ckpt.optimizer is not None:
            opt.load_state_dict(ckpt.optimizer)
        step = ckpt.step
    if step >= steps:
        return ckpt_path
    log = TrainingLog(ckpt_path.parent / f"{kind}_log.jsonl", resume_from_step=step)
    source = Prefetcher(batches, start=step) if prefetch else batches(renderer)

    def save() -> None:
        save_checkpoint(ckpt_path, Checkpoint(kind, meta, net.state_dict(), opt.state_dict(), step, provenance or {}))

    if precision == "bf16":
        net.to(memory_format=torch.channels_last)
    net.train()
    bar = tqdm(total=steps, initial=step, desc=f"train {title}", unit="step", disable=not progress)
    try:
        while step < steps:
            for group in opt.param_groups:
                group["lr"] = lr * 0.5 * (1 + math.cos(math.pi * step / steps))
            batch = source(step)
            with autocast(precision):
                losses = loss(batch)
            total = next(iter(losses.values()))
            opt.zero_grad(set_to_none=True)
            total.backward()
            opt.step()
            step += 1
            if step % 10 == 0 or step == steps:
                log.log(step, **{k: v.item() for k, v in losses.items()})
                if on_step is not None:
                    on_step(step)
            bar.update(1)
            bar.set_postfix(loss=f"{total.item():.4f}")
            if step % checkpoint_every == 0:
                save()
    except KeyboardInterrupt:
        save()
        raise
    finally:
        bar.close()
        if isinstance(source, Prefetcher):
            source.close()
    save()
    net.to(memory_format=torch.contiguous_format)
    log.plot(ckpt_path.parent / f"{kind}_loss.png", title=title)
    return ckpt_path
