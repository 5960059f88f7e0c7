"""Train (or reuse from the cache) everything perception needs for a profile, and find it again.

``train_perception`` runs the three steps in order: the segmentation network of
the profile's objects, one auto-encoder per object, one codebook per object
(and, where the profile asks for it, PoseCNN's rotation head on the segmentation
network's features, :mod:`selfpose.train.rotation_head`).
Each step is cached by what it was built from, so a second call returns at
once and an interrupted call resumes. ``load_perception`` finds a profile's
checkpoint files and loads them with :func:`selfpose.perception.models.load_models`
(the pipeline's side, which knows nothing of profiles).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import asdict, replace
from functools import partial
from pathlib import Path

from selfpose.objects.catalog import Catalog
from selfpose.objects.model import ObjectModel
from selfpose.perception.checkpoint import CheckpointError, load_checkpoint
from selfpose.perception.models import AUTOENCODER_KIND, SEGMENTATION_KIND, PerceptionModels, autoencoder_codebook, load_models
from selfpose.train.autoencoder import autoencoder_meta, train_autoencoder
from selfpose.train.loop import synthetic_provenance
from selfpose.train.profiles import Profile
from selfpose.train.registry import ModelSet, RegistryError, get_set, newest_set, register
from selfpose.train.rotation_head import set_rotation_head
from selfpose.train.segmentation import segmentation_meta, train_segmentation
from selfpose.train.side_by_side import TrainJob, train_side_by_side
from selfpose.train.store import network_dir


def profile_models(profile: Profile, catalog: Catalog, objects: list[str] | None = None) -> list[ObjectModel]:
    names = list(objects) if objects else list(profile.objects)
    return [catalog.get(n) for n in names]


def segmentation_checkpoint(profile: Profile, models: list[ObjectModel], cache_dir=None) -> Path:
    meta = segmentation_meta(models, profile.segmentation, profile.seed)
    return network_dir(cache_dir, "segmentation", meta) / "segmentation.pt"


def autoencoder_checkpoint(profile: Profile, model: ObjectModel, cache_dir=None) -> Path:
    meta = autoencoder_meta(model, profile.autoencoder, profile.seed)
    return network_dir(cache_dir, f"autoencoder-{model.name}", meta) / "autoencoder.pt"


def train_perception(profile: Profile, catalog: Catalog, *, cache_dir=None, progress: bool = True, renderer=None, workers: int | None = 1,
                     beside: Sequence[TrainJob] = ()) -> PerceptionModels:
    """Train whatever of the profile's perception is not cached yet, then load it all.

    ``workers`` > 1 (None: one per core) trains the segmentation network and the auto-encoders side by side
    (:mod:`selfpose.train.side_by_side`), each auto-encoder's codebook built in its worker; 1: one after another here.
    ``beside``: other jobs for the same pool, started after every training (the main job's held-out scenes take
    the core the last auto-encoder leaves idle).
    """
    from selfpose.render.renderer import Renderer

    models = profile_models(profile, catalog)
    own = renderer is None
    renderer = renderer or Renderer()
    try:
        train_side_by_side([*perception_jobs(profile, models, cache_dir), *beside], workers=workers, progress=progress, renderer=renderer, title="train perception")
        perception = load_perception(profile, catalog, cache_dir=cache_dir, progress=progress, renderer=renderer)
        entry = register_synthetic(profile, catalog, cache_dir)
        if profile.rotation_head:  # PoseCNN's baseline head reads the segmentation network's features; it changes none of them
            set_rotation_head(entry, profile, perception.models, cache_dir=cache_dir, progress=progress, renderer=renderer)
        return perception
    finally:
        if own:
            renderer.release()


def perception_jobs(profile: Profile, models: list[ObjectModel], cache_dir=None) -> list[TrainJob]:
    """The profile's trainings from synthetic images not done yet: its segmentation network, then one auto-encoder (and codebook) per object."""
    jobs = []
    if not _trained(segmentation_checkpoint(profile, models, cache_dir), SEGMENTATION_KIND, profile.segmentation.steps):
        jobs.append(TrainJob(f"segmentation ({len(models)} objects)", profile.segmentation.steps, partial(_segmentation_job, models, profile, cache_dir)))
    for m in models:
        if not _trained(autoencoder_checkpoint(profile, m, cache_dir), AUTOENCODER_KIND, profile.autoencoder.steps):
            jobs.append(TrainJob(f"auto-encoder {m.name}", profile.autoencoder.steps, partial(_autoencoder_job, m, profile, cache_dir)))
    return jobs


def _segmentation_job(models: list[ObjectModel], profile: Profile, cache_dir, *, renderer, progress: bool, on_step) -> Path:
    return train_segmentation(models, profile.segmentation, seed=profile.seed, cache_dir=cache_dir, progress=progress, renderer=renderer, on_step=on_step)


def _autoencoder_job(model: ObjectModel, profile: Profile, cache_dir, *, renderer, progress: bool, on_step) -> Path:
    """The auto-encoder, then its codebook (cached: loading the set finds it), while this process holds the network."""
    path = train_autoencoder(model, profile.autoencoder, seed=profile.seed, cache_dir=cache_dir, progress=progress, renderer=renderer, on_step=on_step)
    autoencoder_codebook(model, path, profile.codebook.step_deg, cache_dir=cache_dir, renderer=renderer, progress=progress)
    return path


def _trained(path: Path, kind: str, steps: int) -> bool:
    """Whether the checkpoint at ``path`` is trained to ``steps`` already (nothing to start a worker for)."""
    try:
        return path.is_file() and load_checkpoint(path, kind).step >= steps
    except CheckpointError:
        return False  # another network's file: its training refuses it with the reason


def load_perception(profile: Profile, catalog: Catalog, *, cache_dir=None, progress: bool = False, renderer=None) -> PerceptionModels:
    """Load the profile's trained networks (building missing codebooks); CheckpointError if one is missing."""
    models = profile_models(profile, catalog)
    return load_models(
        segmentation_checkpoint(profile, models, cache_dir),
        {m.name: autoencoder_checkpoint(profile, m, cache_dir) for m in models},
        {m.name: m for m in models},
        codebook_step_deg=profile.codebook.step_deg,
        expect_segmentation=segmentation_meta(models, profile.segmentation, profile.seed),
        expect_autoencoders={m.name: autoencoder_meta(m, profile.autoencoder, profile.seed) for m in models},
        cache_dir=cache_dir,
        renderer=renderer,
        progress=progress,
    )


def synthetic_set_name(profile: Profile) -> str:
    return f"{profile.name}-synthetic"


def register_synthetic(profile: Profile, catalog: Catalog, cache_dir=None) -> ModelSet:
    """Record the profile's synthetic-only networks in the registry as ``<profile>-synthetic`` (once; its time kept)."""
    models = profile_models(profile, catalog)
    entry = ModelSet(
        name=synthetic_set_name(profile), profile=profile.name,
        segmentation=str(segmentation_checkpoint(profile, models, cache_dir)),
        autoencoders={m.name: str(autoencoder_checkpoint(profile, m, cache_dir)) for m in models},
        codebook_step_deg=profile.codebook.step_deg, parent=None, data=synthetic_provenance(profile.seed)["data"],
        settings={"segmentation": asdict(profile.segmentation), "autoencoder": asdict(profile.autoencoder)},
        steps={"segmentation": profile.segmentation.steps, **{f"autoencoder {m.name}": profile.autoencoder.steps for m in models}},
    )
    try:
        old = get_set(entry.name, cache_dir)
        if (old.segmentation, old.autoencoders) == (entry.segmentation, entry.autoencoders):
            return old
    except RegistryError:
        pass
    return register(entry, cache_dir)


def resolve_set(profile: Profile, name: str | None, catalog: Catalog, cache_dir=None) -> ModelSet:
    """The model set ``name``, or the newest of the profile, an experiment's set passed over (registering its synthetic networks if trained but unrecorded).

    RegistryError if there is none, CheckpointError-free: loading checks the files.
    """
    if name:
        return get_set(name, cache_dir)
    newest = newest_set(profile.name, cache_dir)
    if newest is not None:
        return newest
    models = profile_models(profile, catalog)
    if segmentation_checkpoint(profile, models, cache_dir).is_file():
        return register_synthetic(profile, catalog, cache_dir)
    raise RegistryError(f"no networks of the {profile.name} profile yet: train them with `selfpose train perception --profile {profile.name}`")


def set_models(model_set: ModelSet, catalog: Catalog) -> dict[str, ObjectModel]:
    """The set's objects as its networks know them: each with the catalog look the set learned for it, if any."""
    return {n: catalog.get(n, look=model_set.looks.get(n)) for n in model_set.autoencoders}


def load_set(model_set: ModelSet, catalog: Catalog, *, cache_dir=None, progress: bool = False, renderer=None) -> PerceptionModels:
    """Load a registered set (building codebooks of new weights); CheckpointError if a file is missing or does not fit."""
    return load_models(
        model_set.segmentation,
        model_set.autoencoders,
        set_models(model_set, catalog),
        codebook_step_deg=model_set.codebook_step_deg,
        cache_dir=cache_dir,
        renderer=renderer,
        progress=progress,
    )


def with_objects(profile: Profile, objects: list[str] | None) -> Profile:
    """The profile restricted to (or extended with) ``objects`` when given."""
    return replace(profile, objects=tuple(objects)) if objects else profile


def added_set_name(parent: ModelSet, name: str) -> str:
    """The name of ``parent`` with object ``name`` added: ``<parent>+<name>``."""
    return f"{parent.name}+{name}"


def object_networks(model: ObjectModel, profile: Profile, step_deg: float | None = None, *, cache_dir=None, progress: bool = True, renderer=None) -> Path:
    """``model``'s auto-encoder (trained here, or reused from the cache) and its codebook at ``step_deg`` (the profile's by default); the checkpoint."""
    ckpt = train_autoencoder(model, profile.autoencoder, seed=profile.seed, cache_dir=cache_dir, progress=progress, renderer=renderer)
    autoencoder_codebook(model, ckpt, profile.codebook.step_deg if step_deg is None else step_deg, cache_dir=cache_dir, renderer=renderer, progress=progress)
    return Path(ckpt)


def add_object(parent: ModelSet, model: ObjectModel, profile: Profile, *, cache_dir=None, progress: bool = True, renderer=None) -> ModelSet:
    """Register ``parent`` plus ``model`` known by its auto-encoder only (trained here, or reused from the cache), its codebook built.

    The new set is the profile's newest, so estimation, collection and grasping take
    the object at once: with no segmentation class for it, the initializer finds it
    from depth (what stands on the table that no known class explains) and a global
    initialization over its codebook. ``selfpose learn`` then teaches the segmentation its class.
    ValueError where the segmentation has a class for ``model`` (retrain or fine-tune that set instead).
    """
    if parent.data.get("kind") == "added" and parent.data.get("object") == model.name and parent.parent:
        parent = get_set(parent.parent, cache_dir)  # the object imported again: its set is made again from the same parent
    if model.name in parent.segmented:
        raise ValueError(f"model set {parent.name} already segments {model.name}; a changed model needs its networks trained again")
    ckpt = object_networks(model, profile, parent.codebook_step_deg, cache_dir=cache_dir, progress=progress, renderer=renderer)
    entry = ModelSet(
        name=added_set_name(parent, model.name), profile=parent.profile, segmentation=parent.segmentation,
        autoencoders={**parent.autoencoders, model.name: str(ckpt)}, codebook_step_deg=parent.codebook_step_deg,
        parent=parent.name, rotation_head=parent.rotation_head, unsegmented=[*(n for n in parent.unsegmented if n != model.name), model.name],
        looks={n: k for n, k in parent.looks.items() if n != model.name},
        data={"kind": "added", "object": model.name, "model_hash": model.content_hash},
        settings={"autoencoder": asdict(profile.autoencoder)},
        steps={**parent.steps, f"autoencoder {model.name}": profile.autoencoder.steps},
    )
    return register(entry, cache_dir)
