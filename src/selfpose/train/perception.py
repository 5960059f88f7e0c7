"""Train (or reuse from the cache) everything perception needs for a profile, and load it back.

``train_perception`` runs the three steps in order: the segmentation network of
the profile's objects, one auto-encoder per object, one codebook per object.
Each step is cached by what it was built from, so a second call returns at
once and an interrupted call resumes.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from pathlib import Path

from selfpose.objects.catalog import Catalog
from selfpose.objects.model import ObjectModel
from selfpose.perception.autoencoder import Autoencoder
from selfpose.perception.codebook import Codebook, cached_codebook
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.perception.segmentation import SegmentationNet
from selfpose.train.autoencoder import autoencoder_meta, load_autoencoder, train_autoencoder
from selfpose.train.profiles import Profile
from selfpose.train.segmentation import load_segmentation, segmentation_meta, train_segmentation
from selfpose.train.store import network_dir


@dataclass
class PerceptionModels:
    """The trained networks of one profile: what pose initialization and tracking use."""

    classes: list[str]
    models: dict[str, ObjectModel]
    segmentation: SegmentationNet
    autoencoders: dict[str, Autoencoder]
    codebooks: dict[str, Codebook]
    image_size: tuple[int, int]  # (W, H) the segmentation network was trained at
    render_depth: float
    masked_rois: bool = True  # the auto-encoders take RoIs masked by the object's segmentation


def profile_models(profile: Profile, catalog: Catalog, objects: list[str] | None = None) -> list[ObjectModel]:
    names = list(objects) if objects else list(profile.objects)
    return [catalog.get(n) for n in names]


def segmentation_checkpoint(profile: Profile, models: list[ObjectModel], cache_dir=None) -> Path:
    meta = segmentation_meta(models, profile.segmentation, profile.seed)
    return network_dir(cache_dir, "segmentation", meta) / "segmentation.pt"


def autoencoder_checkpoint(profile: Profile, model: ObjectModel, cache_dir=None) -> Path:
    meta = autoencoder_meta(model, profile.autoencoder, profile.seed)
    return network_dir(cache_dir, f"autoencoder-{model.name}", meta) / "autoencoder.pt"


def train_perception(profile: Profile, catalog: Catalog, *, cache_dir=None, progress: bool = True, renderer=None) -> PerceptionModels:
    """Train whatever of the profile's perception is not cached yet, then load it all."""
    from selfpose.render.renderer import Renderer

    models = profile_models(profile, catalog)
    own = renderer is None
    renderer = renderer or Renderer()
    try:
        train_segmentation(models, profile.segmentation, seed=profile.seed, cache_dir=cache_dir, progress=progress, renderer=renderer)
        for model in models:
            train_autoencoder(model, profile.autoencoder, seed=profile.seed, cache_dir=cache_dir, progress=progress, renderer=renderer)
        return load_perception(profile, catalog, cache_dir=cache_dir, progress=progress, renderer=renderer)
    finally:
        if own:
            renderer.release()


def load_perception(profile: Profile, catalog: Catalog, *, cache_dir=None, progress: bool = False, renderer=None) -> PerceptionModels:
    """Load the profile's trained networks (building missing codebooks); CheckpointError if one is missing."""
    models = profile_models(profile, catalog)
    seg_path = segmentation_checkpoint(profile, models, cache_dir)
    seg, _ = load_segmentation(seg_path, expect_meta=segmentation_meta(models, profile.segmentation, profile.seed))
    grid = RotationGrid(profile.codebook.step_deg)
    aes, books = {}, {}
    for model in models:
        path = autoencoder_checkpoint(profile, model, cache_dir)
        aes[model.name], _ = load_autoencoder(path, expect_meta=autoencoder_meta(model, profile.autoencoder, profile.seed))
        books[model.name] = cached_codebook(model, aes[model.name], grid, profile.autoencoder.render_depth, cache_dir=cache_dir, renderer=renderer, progress=progress)
    syn = profile.segmentation.synthetic
    return PerceptionModels(
        classes=[m.name for m in models],
        models={m.name: m for m in models},
        segmentation=seg,
        autoencoders=aes,
        codebooks=books,
        image_size=(syn.width, syn.height),
        render_depth=profile.autoencoder.render_depth,
        masked_rois=profile.autoencoder.augmentation.masked,
    )


def with_objects(profile: Profile, objects: list[str] | None) -> Profile:
    """The profile restricted to (or extended with) ``objects`` when given."""
    return replace(profile, objects=tuple(objects)) if objects else profile
