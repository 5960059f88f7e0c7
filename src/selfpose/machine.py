"""What machine a figure was measured on: CPU model, the vector ISA PyTorch runs, native bfloat16, cores.

Networks trained here, and their speed, depend on these; every benchmark prints
:func:`describe` beside its figures.
"""

from __future__ import annotations

import os
import platform
from pathlib import Path

import torch

from selfpose.precision import cpu_has_bf16


def cpu_model() -> str:
    """The CPU's model name (from /proc/cpuinfo on Linux, else the platform's processor string)."""
    info = Path("/proc/cpuinfo")
    if info.exists():
        for line in info.read_text(errors="replace").splitlines():
            if line.lower().startswith("model name"):
                return line.split(":", 1)[1].strip()
    return platform.processor() or platform.machine()


def describe() -> str:
    """One line: CPU model, cores, the ISA PyTorch dispatches to (honours ATEN_CPU_CAPABILITY), bfloat16, torch and python versions."""
    return (f"{cpu_model()}, {os.cpu_count()} cores, torch {torch.__version__} on {torch.backends.cpu.get_cpu_capability()}"
            f" ({'native' if cpu_has_bf16() else 'no'} bfloat16), python {platform.python_version()}")
