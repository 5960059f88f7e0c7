"""Where trained networks live: ``<cache>/networks/<kind>-<key>/``, keyed by what they were built from."""

from __future__ import annotations

import hashlib
import json
from pathlib import Path
from typing import Any

from selfpose.cache import resolve_cache_dir


def content_key(meta: dict[str, Any]) -> str:
    """12 hex digits of SHA-256 over the JSON of ``meta`` (sorted keys)."""
    return hashlib.sha256(json.dumps(meta, sort_keys=True, default=str).encode()).hexdigest()[:12]


def network_dir(cache_dir, kind: str, meta: dict[str, Any]) -> Path:
    """Folder of the network of ``kind`` trained from exactly ``meta`` (models, settings, seed)."""
    return resolve_cache_dir(cache_dir) / "networks" / f"{kind}-{content_key(meta)}"
