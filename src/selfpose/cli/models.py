"""``selfpose models``: the registered sets of perception networks and what made each."""

from __future__ import annotations

import time
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption

app = typer.Typer(help="Registered model sets: synthetic-only and fine-tuned networks, with their provenance.", no_args_is_help=True)

ModelsOption = Annotated[str | None, typer.Option("--models", help="A registered model set (`selfpose models list`); default: the newest of the profile.")]


@app.command("list")
def list_models(
    profile: Annotated[str | None, typer.Option("--profile", help="Only this profile's sets.")] = None,
    cache: CacheOption = None,
) -> None:
    """Every registered set, newest first: parent, data, steps."""
    from rich.console import Console
    from rich.table import Table

    from selfpose.train.registry import list_sets, registry_dir

    sets = list_sets(cache, profile)
    if not sets:
        typer.echo(f"no model sets in {registry_dir(cache)} yet: `selfpose train perception` or `selfpose run` registers them")
        return
    table = Table(title=f"model sets in {registry_dir(cache)}")
    for col in ("name", "profile", "created", "parent", "data", "steps"):
        table.add_column(col)
    for s in sets:
        if s.data.get("kind") == "added":
            data = f"{s.data.get('object', '?')} added (auto-encoder only)"
        elif s.data.get("kind") == "collected":
            data = f"{s.data.get('images', '?')} collected images ({len(s.data.get('scenes', []))} scenes, {str(s.data.get('hash', ''))[:8]})"
        else:
            data = f"synthetic, seed {s.data.get('seed', '?')}"
        if s.experiment:
            data += f"; for {s.experiment}"
        steps = f"seg {s.steps.get('segmentation', '?')}, ae {max((v for k, v in s.steps.items() if k.startswith('autoencoder')), default='?')}"
        if s.rotation_head:
            steps += f", PoseCNN head {s.steps.get('rotation head', '?')}"
        table.add_row(s.name, s.profile, time.strftime("%Y-%m-%d %H:%M", time.localtime(s.created)), s.parent or "–", data, steps)
    Console().print(table)


@app.command("show")
def show_model(name: Annotated[str, typer.Argument(help="A registered set.")], cache: CacheOption = None) -> None:
    """One set's full record and its lineage back to the synthetic networks."""
    import json
    from dataclasses import asdict

    from selfpose.train.registry import lineage

    chain = lineage(name, cache)
    typer.echo(json.dumps(asdict(chain[0]), indent=1, sort_keys=True))
    typer.echo("lineage: " + " ← ".join(s.name for s in chain))


def resolve_models(prof, models: str | None, catalog, cache, renderer):
    """The networks of ``--models`` (or the profile's newest set) loaded; one-line errors."""
    from selfpose.cli.common import UserError
    from selfpose.perception.checkpoint import CheckpointError
    from selfpose.train.perception import load_set, resolve_set

    model_set = resolve_set(prof, models, catalog, cache)
    if model_set.profile != prof.name:
        raise UserError(f"model set {model_set.name!r} belongs to the {model_set.profile} profile, not {prof.name}")
    try:
        return load_set(model_set, catalog, cache_dir=cache, renderer=renderer, progress=True)
    except CheckpointError as e:
        raise UserError(f"{e} (model set {model_set.name})") from e


def set_objects(prof, models: str | None, catalog, cache) -> tuple[str, list[str]]:
    """(what knows them, objects) of ``--models`` (or the profile's newest set), read from the registry without loading a network.

    With no ``--models`` and no networks of the profile yet, the profile's objects (loading
    the networks then says how to train them); a ``--models`` set that does not exist is a one-line error.
    """
    from selfpose.cli.common import UserError
    from selfpose.train.perception import resolve_set
    from selfpose.train.registry import RegistryError

    try:
        model_set = resolve_set(prof, models, catalog, cache)
    except RegistryError as e:
        if models is None:
            return f"the {prof.name} profile", list(prof.objects)
        raise UserError(str(e)) from e
    if model_set.profile != prof.name:
        raise UserError(f"model set {model_set.name!r} belongs to the {model_set.profile} profile, not {prof.name}")
    return model_set.name, model_set.objects
