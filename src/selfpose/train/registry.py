"""The model registry: named sets of perception networks and what made each.

A *model set* is what the pipeline runs with: one segmentation checkpoint and
one auto-encoder checkpoint per object (their codebooks follow from the
weights; an object added to the catalog after the segmentation network was
trained has an auto-encoder and no class, and is listed in ``unsegmented``), and, where PoseCNN's baseline was trained for it, a rotation head
that reads that segmentation network's features. Every set trained or fine-tuned is recorded as one JSON file,
``<cache>/registry/<name>.json``, with its parent set, the data it learned from
(synthetic scenes of a seed, or collected scenes and their content hash), its
settings and step counts. The checkpoints hold the same provenance
(:mod:`selfpose.perception.checkpoint`), so a file found alone can be traced too.

Names: ``<profile>-synthetic`` for the networks trained on synthetic images
only, ``<profile>-r<k>`` for round ``k`` of ``selfpose loop``, and what a caller
chooses otherwise. Commands take ``--models NAME``; the default is the newest
set of the profile.
"""

from __future__ import annotations

import json
import re
import time
from dataclasses import asdict, dataclass, field
from pathlib import Path
from typing import Any

from selfpose.cache import atomic_write_bytes, resolve_cache_dir
from selfpose.data.bop import SCENE_GT

REGISTRY_DIR = "registry"
_NAME = re.compile(r"^[A-Za-z0-9][A-Za-z0-9_.+-]*$")


class RegistryError(Exception):
    """A model set that does not exist or cannot be read; the message names it and what exists."""


@dataclass
class ModelSet:
    """One registered set of networks; paths are absolute checkpoint files."""

    name: str
    profile: str
    segmentation: str
    autoencoders: dict[str, str]
    codebook_step_deg: float
    parent: str | None = None
    rotation_head: str | None = None  # PoseCNN's head beside this segmentation network (the baseline; optional)
    unsegmented: list[str] = field(default_factory=list)  # objects it knows by auto-encoder only (no segmentation class: found from depth)
    looks: dict[str, str] = field(default_factory=dict)  # object → the catalog look its networks learned (Catalog.get(name, look=)); others: the catalog's own
    data: dict[str, Any] = field(default_factory=dict)  # {"kind": "synthetic", "seed"} or {"kind": "collected", "scenes", "hash", "images"}
    settings: dict[str, Any] = field(default_factory=dict)
    steps: dict[str, int] = field(default_factory=dict)
    created: float = 0.0
    experiment: str | None = None  # what an experiment's set is for (Table I's shares, the per-frame ablation); None: the loop's own

    @property
    def objects(self) -> list[str]:
        """Every object the set can estimate."""
        return list(self.autoencoders)

    @property
    def segmented(self) -> list[str]:
        """The objects its segmentation network has a class for."""
        return [n for n in self.autoencoders if n not in self.unsegmented]


def registry_dir(cache_dir=None) -> Path:
    return resolve_cache_dir(cache_dir) / REGISTRY_DIR


def check_name(name: str) -> str:
    if not _NAME.match(name or ""):
        raise RegistryError(f"model set name {name!r} must be letters, digits and . _ + - (not starting with a symbol)")
    return name


def register(model_set: ModelSet, cache_dir=None) -> ModelSet:
    """Record ``model_set`` (replacing a set of the same name); its ``created`` time is set now if not given."""
    check_name(model_set.name)
    if not model_set.created:
        model_set.created = time.time()
    path = registry_dir(cache_dir) / f"{model_set.name}.json"
    atomic_write_bytes(path, json.dumps(asdict(model_set), indent=1, sort_keys=True).encode())
    return model_set


def _read(path: Path) -> ModelSet:
    try:
        raw = json.loads(path.read_text())
        return ModelSet(**raw)
    except (OSError, json.JSONDecodeError, TypeError) as e:
        raise RegistryError(f"registry entry {path} is not readable ({e}); delete it") from e


def list_sets(cache_dir=None, profile: str | None = None) -> list[ModelSet]:
    """Every registered set (of ``profile`` if given), newest first."""
    folder = registry_dir(cache_dir)
    sets = [_read(p) for p in sorted(folder.glob("*.json"))] if folder.is_dir() else []
    return sorted((s for s in sets if profile is None or s.profile == profile), key=lambda s: s.created, reverse=True)


def get_set(name: str, cache_dir=None) -> ModelSet:
    path = registry_dir(cache_dir) / f"{check_name(name)}.json"
    if not path.is_file():
        known = ", ".join(s.name for s in list_sets(cache_dir)) or "none yet (train first: `selfpose train perception`)"
        raise RegistryError(f"no model set {name!r} in {registry_dir(cache_dir)}; registered: {known}")
    return _read(path)


def newest_set(profile: str, cache_dir=None) -> ModelSet | None:
    """The newest set of ``profile`` whose checkpoint files all exist, an experiment's set passed over, or None.

    The main job registers its experiments' sets after the last round's (Table I's shares, the
    per-frame ablation: the loop before scene fusion); a command's default is the loop's newest.
    """
    for s in list_sets(cache_dir, profile):
        if s.experiment is None and Path(s.segmentation).is_file() and all(Path(p).is_file() for p in s.autoencoders.values()):
            return s
    return None


def lineage(name: str, cache_dir=None) -> list[ModelSet]:
    """The set and its ancestors, the set first."""
    out, seen = [], set()
    current: str | None = name
    while current and current not in seen:
        seen.add(current)
        s = get_set(current, cache_dir)
        out.append(s)
        current = s.parent
    return out


def segmentation_scenes(name: str, cache_dir=None) -> list[Path]:
    """The collected scenes the set's segmentation network was fine-tuned on, those still on disk.

    Along the lineage: a set that added an object by auto-encoder only keeps its
    parent's segmentation (and so its scenes); a fine-tuned set's scenes are its
    collections' (a round's fine-tuning takes every round so far), a learned set's
    also those it replayed. A synthetic-only set has none.
    """
    for s in lineage(name, cache_dir):
        kind = s.data.get("kind")
        if kind == "added":
            continue
        scenes = [*s.data.get("replayed", []), *s.data.get("scenes", [])] if kind in ("collected", "learned") else []
        return [Path(p) for p in dict.fromkeys(scenes) if (Path(p) / SCENE_GT).is_file()]
    return []
