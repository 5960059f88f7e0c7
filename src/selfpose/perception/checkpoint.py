"""Checkpoints: plain state_dicts written atomically and loaded with ``weights_only=True``.

A checkpoint file holds one dict::

    {"format": 1, "kind": "segmentation", "meta": {...}, "model": state_dict,
     "optimizer": state_dict | None, "step": int, "provenance": {...}}

``meta`` records what the network was built from (architecture settings, class
names, model hashes), so a checkpoint that does not fit the network it is
loaded into is refused with a message naming the file, never silently
replaced by a random model. ``provenance`` records where the weights came
from: the parent weights they continued from (``None`` when trained from
scratch) and the data they were trained on (synthetic scenes of a seed, or a
collected dataset and its hash), so that a fine-tuned network can be told
apart from its parent and traced back to it. Provenance is a record, not part
of the cache key; checkpoints written before it existed load with an empty one.
"""

from __future__ import annotations

import io
import json
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import torch

from selfpose.cache import atomic_write_bytes

FORMAT = 1


class CheckpointError(Exception):
    """A checkpoint is missing, corrupt, or does not match the network; the message names the file."""


@dataclass
class Checkpoint:
    kind: str
    meta: dict[str, Any]
    model: dict[str, torch.Tensor]
    optimizer: dict[str, Any] | None = None
    step: int = 0
    provenance: dict[str, Any] = field(default_factory=dict)  # {"parent": weights hash | None, "data": {...}}


def save_checkpoint(path: str | Path, ckpt: Checkpoint) -> None:
    """Write ``ckpt`` to ``path`` via a temporary file and a rename (an interrupted write leaves the old one)."""
    buf = io.BytesIO()
    # meta goes through JSON so that only plain types end up in the file.
    torch.save(
        {
            "format": FORMAT,
            "kind": ckpt.kind,
            "meta": json.loads(json.dumps(ckpt.meta)),
            "model": ckpt.model,
            "optimizer": ckpt.optimizer,
            "step": int(ckpt.step),
            "provenance": json.loads(json.dumps(ckpt.provenance)),
        },
        buf,
    )
    atomic_write_bytes(Path(path), buf.getvalue())


def load_checkpoint(path: str | Path, kind: str, expect_meta: dict[str, Any] | None = None) -> Checkpoint:
    """Read a checkpoint of ``kind``; where ``expect_meta`` is given, each of its keys must match.

    Raises:
        CheckpointError: missing file, not a checkpoint, another kind, or mismatched settings.
    """
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"checkpoint {path} does not exist")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # torch raises many types for damaged files
        raise CheckpointError(f"checkpoint {path} is corrupt or not a selfpose checkpoint ({type(e).__name__}); delete it to retrain") from e
    if not isinstance(raw, dict) or raw.get("format") != FORMAT or "model" not in raw:
        raise CheckpointError(f"checkpoint {path} is not a selfpose checkpoint (format {raw.get('format') if isinstance(raw, dict) else '?'})")
    if raw.get("kind") != kind:
        raise CheckpointError(f"checkpoint {path} holds a {raw.get('kind')!r} network, not {kind!r}")
    meta = raw.get("meta") or {}
    for key, want in (expect_meta or {}).items():
        want = json.loads(json.dumps(want))
        if want != meta.get(key):
            diff = _differences(meta.get(key), want, key)
            raise CheckpointError(f"checkpoint {path} was trained with other settings ({'; '.join(diff[:3])}); retrain or point to another file")
    return Checkpoint(kind=kind, meta=meta, model=raw["model"], optimizer=raw.get("optimizer"), step=int(raw.get("step", 0)), provenance=raw.get("provenance") or {})


def _differences(have: Any, want: Any, prefix: str) -> list[str]:
    """Human-readable 'key: have → want' lines for nested dicts."""
    if isinstance(have, dict) and isinstance(want, dict):
        out = []
        for k in sorted(set(have) | set(want), key=str):
            out += _differences(have.get(k), want.get(k), f"{prefix}.{k}")
        return out
    return [] if have == want else [f"{prefix}: {have!r} → {want!r}"]


def load_state(module: torch.nn.Module, ckpt: Checkpoint, path: str | Path) -> None:
    """Load ``ckpt.model`` into ``module`` strictly; a shape or key mismatch names the file."""
    try:
        module.load_state_dict(ckpt.model, strict=True)
    except RuntimeError as e:
        first = str(e).strip().splitlines()
        detail = first[1].strip() if len(first) > 1 else first[0]
        raise CheckpointError(f"checkpoint {path} does not fit the network: {detail}") from e
