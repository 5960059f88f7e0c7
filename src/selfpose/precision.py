"""Numeric precision of training and of the particle filter: float32, or bfloat16 mixed precision where the hardware has it.

With ``"auto"``, training uses bfloat16 autocast (weights, optimizer state and
losses stay float32) on CPUs with native bfloat16 (AVX512-BF16 / AMX) and on
CUDA devices that support it, and float32 elsewhere: on the 2-core development
machine bfloat16 with channels-last tensors trains the segmentation network
1.75× and the auto-encoders 1.2–1.9× faster. Codebooks and the gate's
encodings stay float32, so a codebook does not depend on where it was built
and the gate's verdict does not move with the CPU; the particle filter's
RoI encodings (hundreds per step) use the same ``"auto"`` rule
(:attr:`selfpose.estimation.rbpf.FilterSettings.encoder_precision`).
"""

from __future__ import annotations

import contextlib
from typing import Literal

import torch

Precision = Literal["auto", "fp32", "bf16"]


def cpu_has_bf16() -> bool:
    """True when oneDNN has native bfloat16 kernels on this CPU (AVX512-BF16 or AMX)."""
    try:
        return bool(torch.ops.mkldnn._is_mkldnn_bf16_supported())
    except (AttributeError, RuntimeError):
        return False


def resolve(precision: Precision, device: str = "cpu") -> str:
    """``"fp32"`` or ``"bf16"`` for ``precision`` on ``device``."""
    if precision not in ("auto", "fp32", "bf16"):
        raise ValueError(f"precision must be 'auto', 'fp32' or 'bf16', got {precision!r}")
    if precision != "auto":
        return precision
    if device.startswith("cuda"):
        return "bf16" if torch.cuda.is_available() and torch.cuda.is_bf16_supported() else "fp32"
    return "bf16" if cpu_has_bf16() else "fp32"


def autocast(precision: str, device: str = "cpu") -> contextlib.AbstractContextManager:
    """The autocast context of a resolved precision (a no-op for float32)."""
    if precision == "bf16":
        return torch.autocast(device.split(":")[0], dtype=torch.bfloat16)
    return contextlib.nullcontext()


def channels_last(x: torch.Tensor, precision: str) -> torch.Tensor:
    """``x`` in channels-last memory order when training in bfloat16 (where oneDNN is fastest), else unchanged."""
    return x.contiguous(memory_format=torch.channels_last) if precision == "bf16" and x.dim() == 4 else x
