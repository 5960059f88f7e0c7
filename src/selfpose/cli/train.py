"""``selfpose train`` and ``selfpose codebook``: the perception networks of a profile."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError

app = typer.Typer(help="Train the perception networks on synthetic data.", no_args_is_help=True)
codebook_app = typer.Typer(help="Codebooks of auto-encoder codes over the rotation grid.", no_args_is_help=True)

ProfileOption = Annotated[str, typer.Option("--profile", help="quick (minutes on a laptop CPU) or paper (full sizes).")]
StepsOption = Annotated[int | None, typer.Option("--steps", help="Override the profile's number of training steps.")]
FreshOption = Annotated[bool, typer.Option("--fresh", help="Start from scratch instead of resuming a checkpoint.")]
PrecisionOption = Annotated[str | None, typer.Option("--precision", help="auto (bfloat16 where the hardware has it), fp32 or bf16; default: the profile's.")]


def _profile(name: str, objects: list[str] | None):
    from selfpose.train.perception import with_objects
    from selfpose.train.profiles import get_profile

    try:
        return with_objects(get_profile(name), objects)
    except ValueError as e:
        raise UserError(str(e)) from e


def _overridden(cfg, steps: int | None, precision: str | None):
    """A training config with the command line's overrides."""
    from dataclasses import replace

    from selfpose.precision import resolve

    if precision is not None:
        try:
            resolve(precision)
        except ValueError as e:
            raise UserError(str(e)) from e
        cfg = replace(cfg, precision=precision)
    return cfg if steps is None else replace(cfg, steps=steps)


ProcessesOption = Annotated[int | None, typer.Option("--processes", min=1, help="Train the networks side by side in this many processes (default: one per core; 1: one after another in this one).")]


@app.command("perception")
def perception(
    profile: ProfileOption = "quick",
    processes: ProcessesOption = None,
    cache: CacheOption = None,
) -> None:
    """Everything perception needs, on synthetic images: segmentation, auto-encoders, codebooks; registered as <profile>-synthetic."""
    from selfpose.objects.catalog import Catalog
    from selfpose.train.perception import register_synthetic, train_perception

    prof = _profile(profile, None)
    catalog = Catalog(cache)
    train_perception(prof, catalog, cache_dir=cache, progress=True, workers=processes)
    typer.echo(f"model set {register_synthetic(prof, catalog, cache).name} (`selfpose models list`)")


@app.command("finetune")
def finetune(
    datasets: Annotated[list[Path], typer.Argument(help="Collected BOP datasets (`selfpose collect --out ...`).")],
    name: Annotated[str, typer.Option("--name", help="Name of the new model set.")],
    profile: ProfileOption = "quick",
    parent: Annotated[str | None, typer.Option("--parent", help="Model set to continue from (default: <profile>-synthetic).")] = None,
    share: Annotated[float, typer.Option("--share", help="Share of the datasets' scenes to learn from (0–1], nested by seed.")] = 1.0,
    processes: ProcessesOption = None,
    cache: CacheOption = None,
) -> None:
    """Fine-tune a model set's networks on self-labelled data mixed with synthetic data; register the result."""
    from selfpose.data.bop import DatasetError
    from selfpose.data.collected import select_scenes
    from selfpose.objects.catalog import Catalog
    from selfpose.train.finetune import finetune_perception
    from selfpose.train.perception import set_models, synthetic_set_name
    from selfpose.train.registry import check_name, get_set

    prof = _profile(profile, None)
    check_name(name)
    base = get_set(parent or synthetic_set_name(prof), cache)
    try:
        scenes = [sc for d in datasets for sc in select_scenes(d, share, prof.seed)]
    except (DatasetError, ValueError) as e:
        raise UserError(str(e)) from e
    if not scenes:
        raise UserError(f"no finished scenes in {', '.join(map(str, datasets))}")
    catalog = Catalog(cache)
    models = set_models(base, catalog)
    child = finetune_perception(base, prof, models, scenes, name, cache_dir=cache, progress=True, workers=processes)
    typer.echo(f"model set {child.name}: fine-tuned from {base.name} on {child.data['images']} images of {len(scenes)} scenes")


@app.command("segmentation")
def segmentation(
    profile: ProfileOption = "quick",
    objects: Annotated[list[str] | None, typer.Option("--object", help="Objects to learn (repeatable; default: the profile's).")] = None,
    steps: StepsOption = None,
    precision: PrecisionOption = None,
    fresh: FreshOption = False,
    cache: CacheOption = None,
) -> None:
    """Train the segmentation and centre-voting network on synthetic scenes (resumes by default)."""
    from selfpose.objects.catalog import Catalog
    from selfpose.train.perception import profile_models
    from selfpose.train.segmentation import train_segmentation

    prof = _profile(profile, objects)
    cfg = _overridden(prof.segmentation, steps, precision)
    models = profile_models(prof, Catalog(cache))
    path = train_segmentation(models, cfg, seed=prof.seed, cache_dir=cache, resume=not fresh)
    typer.echo(f"segmentation network: {path}\nloss curves: {path.parent / 'segmentation_loss.png'}")


@app.command("autoencoder")
def autoencoder(
    objects: Annotated[list[str] | None, typer.Argument(help="Objects (default: the profile's).")] = None,
    profile: ProfileOption = "quick",
    steps: StepsOption = None,
    precision: PrecisionOption = None,
    fresh: FreshOption = False,
    cache: CacheOption = None,
) -> None:
    """Train one augmented auto-encoder per object (resumes by default)."""
    from selfpose.objects.catalog import Catalog
    from selfpose.train.autoencoder import train_autoencoder
    from selfpose.train.perception import profile_models

    prof = _profile(profile, objects)
    cfg = _overridden(prof.autoencoder, steps, precision)
    for model in profile_models(prof, Catalog(cache)):
        path = train_autoencoder(model, cfg, seed=prof.seed, cache_dir=cache, resume=not fresh)
        typer.echo(f"{model.name}: {path}")


@codebook_app.command("build")
def build(
    objects: Annotated[list[str] | None, typer.Argument(help="Objects (default: the profile's).")] = None,
    profile: ProfileOption = "quick",
    cache: CacheOption = None,
) -> None:
    """Build (or find in the cache) the codebook of each object's trained auto-encoder."""
    from selfpose.objects.catalog import Catalog
    from selfpose.perception.codebook import cached_codebook, codebook_path
    from selfpose.perception.models import load_autoencoder
    from selfpose.perception.rotation_grid import RotationGrid
    from selfpose.train.autoencoder import autoencoder_meta
    from selfpose.train.perception import autoencoder_checkpoint, profile_models

    prof = _profile(profile, objects)
    grid = RotationGrid(prof.codebook.step_deg)
    for model in profile_models(prof, Catalog(cache)):
        path = autoencoder_checkpoint(prof, model, cache)
        if not path.exists():
            raise UserError(f"no trained auto-encoder for {model.name} in profile {prof.name}; run `selfpose train autoencoder {model.name} --profile {prof.name}` first")
        net, _ = load_autoencoder(path, expect_meta=autoencoder_meta(model, prof.autoencoder, prof.seed))
        book = cached_codebook(model, net, grid, prof.autoencoder.render_depth, cache_dir=cache, progress=True)
        typer.echo(f"{model.name}: {book.codes.shape[0]} codes ({grid.shape[0]}×{grid.shape[1]}×{grid.shape[2]}) → {codebook_path(cache, model, net, grid)}")
