"""``selfpose collect``: the robot labels its own data in the simulated cell, scene after scene, into a BOP dataset."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError
from selfpose.cli.models import ModelsOption, resolve_models, set_objects
from selfpose.cli.train import ProfileOption


def collect(
    out: Annotated[Path, typer.Option("--out", help="Dataset folder (BOP format; created, or resumed where a run stopped).")],
    scenes: Annotated[int, typer.Option("--scenes", min=1, help="Scenes to collect in all (a resumed run counts the scenes already done).")] = 10,
    objects: Annotated[list[str] | None, typer.Option("--objects", help="Objects to collect (repeatable; default: all the model set's networks know).")] = None,
    profile: ProfileOption = "quick",
    interaction: Annotated[str, typer.Option("--interaction", help="How the robot changes a scene: alternate (grasp, push, ...), grasp, push or none.")] = "alternate",
    single: Annotated[int | None, typer.Option("--single", min=0, help="Scenes of one object each at the start (the curriculum; default: one per object).")] = None,
    clutter: Annotated[int | None, typer.Option("--clutter", min=1, help="Objects in each clutter scene, chosen per setup (default 3).")] = None,
    clutter_choice: Annotated[str, typer.Option("--clutter-choice", help="Which objects a clutter setup holds: fewest_labels (those labelled least so far) or random.")] = "fewest_labels",
    frame_step: Annotated[float | None, typer.Option("--frame-step", help="Degrees of azimuth between two frames of the sweep.")] = None,
    particles: Annotated[int | None, typer.Option("--particles", min=1, help="Particles per object while tracking (default 100).")] = None,
    labels: Annotated[str, typer.Option("--labels", help="fused: one pose per object per scene from every view (scene fusion); per_frame: each frame judged alone.")] = "fused",
    seed: Annotated[int, typer.Option("--seed", help="Seed of the world and of the run.")] = 0,
    models: ModelsOption = None,
    workers: Annotated[int | None, typer.Option("--workers", min=1, help="Collect in this many simulated cells at once, one Ray worker each (default: one process, no Ray).")] = None,
    address: Annotated[str | None, typer.Option("--address", help="A running Ray cluster to put the workers on (default: a local one on this machine's cores).")] = None,
    cache: CacheOption = None,
) -> None:
    """Present objects, initialize and track their poses over the way points, fuse each scene's views into labels, push or grasp, repeat."""
    from selfpose.cli.estimate import _known_names, _profile, _renderer
    from selfpose.collect.loop import CollectSettings, Curriculum
    from selfpose.collect.run import collect_in_cell
    from selfpose.collect.waypoints import DEFAULT_POLICY
    from selfpose.data.bop import dataset_stats
    from selfpose.estimation.tracking import TrackSettings
    from selfpose.objects.catalog import Catalog
    from selfpose.world.config import WorldConfig
    from selfpose.world.factory import make_world

    prof = _profile(profile)
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder")
    catalog = Catalog(cache)
    known = set_objects(prof, models, catalog, cache)
    names = _known_names(objects, known) if objects else list(known[1])
    try:
        settings = CollectSettings(
            scenes=scenes,
            curriculum=Curriculum(single_object_scenes=single, clutter_choice=clutter_choice, **({"clutter_objects": clutter} if clutter else {})),
            policy=replace(DEFAULT_POLICY, frame_step_deg=frame_step) if frame_step is not None else DEFAULT_POLICY,
            track=TrackSettings(particles=particles) if particles is not None else TrackSettings(),
            interaction=interaction,
            labels=labels,
            seed=seed,
        )
    except ValueError as e:
        raise UserError(str(e)) from e
    if address and not workers:
        raise UserError("--address needs --workers (how many cells to run on the cluster)")
    if workers:
        summary = _collect_parallel(prof, models, catalog, cache, settings, out, names, WorldConfig(seed=seed), workers, address)
    else:
        with _renderer() as renderer:
            perception = resolve_models(prof, models, catalog, cache, renderer)
            with make_world(WorldConfig(seed=seed), catalog, cache) as world:
                summary = collect_in_cell(world.robot, world.camera, world.workspace, perception, settings, out, names, renderer=renderer, cache_dir=cache)
    s = dataset_stats(out)
    per = ", ".join(f"{n} {c:,}" for n, c in s.instances_per_object.items()) or "none"
    typer.echo(f"{out}: {s.scenes} scenes, {s.images:,} images, {s.instances:,} instances ({per}); "
               f"{summary.interventions} human interventions in {summary.scenes} scenes")
    typer.echo(f"run log: {out / 'collect_log.jsonl'}; look at the labels with `selfpose dataset show {out}`")


def _collect_parallel(prof, models: str | None, catalog, cache, settings, out: Path, names: list[str], world, workers: int, address: str | None):
    """``--workers``: every cell loads the model set itself; the driver only resolves its name and moves the scenes in."""
    from selfpose.cli.cell import SimulatedCell
    from selfpose.collect.parallel import collect_parallel
    from selfpose.train.perception import resolve_set

    model_set = resolve_set(prof, models, catalog, cache)
    if model_set.profile != prof.name:
        raise UserError(f"model set {model_set.name!r} belongs to the {model_set.profile} profile, not {prof.name}")
    unknown = [n for n in names if n not in model_set.autoencoders]
    if unknown:
        raise UserError(f"the networks of {model_set.name} do not know {', '.join(unknown)}")
    cell = SimulatedCell(model_set.name, settings, world, str(cache) if cache else None)
    return collect_parallel(cell, settings, out, names, {n: catalog.get(n) for n in names}, workers=workers, address=address)
