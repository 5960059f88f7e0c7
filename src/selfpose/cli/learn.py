"""``selfpose learn NAME``: the robot collects scenes of an added object, fine-tunes the networks with a class for it, and reports before and after."""

from __future__ import annotations

from dataclasses import replace
from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError
from selfpose.cli.models import ModelsOption
from selfpose.cli.train import ProfileOption


def learn(
    name: Annotated[str, typer.Argument(help="An object added with `selfpose objects add` (known to the networks by its auto-encoder only).")],
    out: Annotated[Path | None, typer.Option("--out", help="Job folder (created; a job stopped there resumes). Default: out/learn-NAME.")] = None,
    single: Annotated[int, typer.Option("--single", min=0, help="Scenes of the object alone.")] = 2,
    clutter: Annotated[int, typer.Option("--clutter", min=0, help="Then scenes of it beside the objects the networks segment.")] = 2,
    heldout: Annotated[int, typer.Option("--heldout", min=1, help="Held-out scenes (4 views each) the report scores before and after on.")] = 6,
    replay: Annotated[float, typer.Option("--replay", min=0.0, max=0.95,
                                          help="Share of fine-tuning's real images from the scenes the networks learnt from before (keeps the known objects' look).")] = 0.5,
    look: Annotated[bool, typer.Option("--look/--no-look",
                                       help="An untextured import (one plain colour): learn its colours from the labels before fine-tuning.")] = True,
    seed: Annotated[int, typer.Option("--seed", min=0, help="Seed of the world and of the collection.")] = 0,
    profile: ProfileOption = "quick",
    models: ModelsOption = None,
    cache: CacheOption = None,
) -> None:
    """Teach the networks an added object's look: collect, fine-tune with a class for it (from the set's weights), score before and after."""
    from selfpose.evaluate.learn import SimulatedLearn
    from selfpose.pipeline.learn import LearnJob, LearnSettings
    from selfpose.train.profiles import get_profile
    from selfpose.train.registry import RegistryError

    out = out or Path("out") / f"learn-{name}"
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder")
    try:
        prof = get_profile(profile)
        base = LearnSettings()
        settings = replace(base, single_scenes=single, clutter_scenes=clutter, heldout=replace(base.heldout, scenes=heldout),
                           replay_share=replay, learn_look=look, seed=seed)
        job = LearnJob(out, SimulatedLearn.harness(), name, prof, parent=models, settings=settings, cache_dir=cache, say=typer.echo)
    except (ValueError, RegistryError) as e:
        raise UserError(str(e)) from e
    report = job.run()
    typer.echo(f"learned {name}: model set {job.learned_name} (the profile's newest); report: {report}")
