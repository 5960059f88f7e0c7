"""``selfpose run``, ``selfpose loop`` and ``selfpose experiment``: the main job and its parts, resumable."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError
from selfpose.cli.train import ProfileOption

OutOption = Annotated[Path, typer.Option("--out", help="Run folder (created; a run stopped there resumes).")]


SeedOption = Annotated[int, typer.Option("--seed", min=0, help="Seed of the networks' training, the collection and the splits (another seed: another run; "
                                                                 "keep each seed's networks apart with --cache).")]


WorkersOption = Annotated[int | None, typer.Option("--workers", min=1, help="Collect in this many simulated cells at once, one Ray worker each (default: in this process).")]


def _job(out: Path, profile: str, cache, rounds: int | None = None, seed: int = 0, workers: int | None = None):
    from dataclasses import replace

    from selfpose.evaluate.job import SimulatedRun
    from selfpose.pipeline.job import MainJob, run_settings
    from selfpose.train.profiles import PROFILES, get_profile

    if profile not in PROFILES:
        raise UserError(f"--profile must be one of {', '.join(PROFILES)}; got {profile!r}")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder")
    settings = replace(run_settings(profile), seed=seed)
    if rounds is not None:
        settings = replace(settings, rounds=rounds)
    try:
        return MainJob(out, SimulatedRun.harness(), replace(get_profile(profile), seed=seed), settings=settings, cache_dir=cache, say=typer.echo, workers=workers)
    except ValueError as e:
        raise UserError(str(e)) from e


def run(
    out: OutOption = Path("out"),
    profile: ProfileOption = "quick",
    cache: CacheOption = None,
    seed: SeedOption = 0,
    workers: WorkersOption = None,
) -> None:
    """The whole loop: catalog, synthetic training, collection, fine-tuning, held-out evaluation, Tables I and II, the pose figure, the report."""
    report = _job(out, profile, cache, seed=seed, workers=workers).run()
    typer.echo(f"report: {report}" if report else "stopped before the report")


def loop(
    rounds: Annotated[int, typer.Option("--rounds", min=1, help="Rounds of collection and fine-tuning.")] = 1,
    out: OutOption = Path("out"),
    profile: ProfileOption = "quick",
    cache: CacheOption = None,
    seed: SeedOption = 0,
    workers: WorkersOption = None,
) -> None:
    """Alternate collection and fine-tuning for --rounds rounds, each collecting with the newest networks; held-out scores after each."""
    _job(out, profile, cache, rounds=rounds, seed=seed, workers=workers).run_rounds()
    typer.echo(f"rounds: {out / 'results' / 'rounds.json'}; models: `selfpose models list --profile {profile}`")


def experiment(
    name: Annotated[str, typer.Argument(help="table1, poses, grasping, example or labels.")],
    out: OutOption = Path("out"),
    profile: ProfileOption = "quick",
    cache: CacheOption = None,
) -> None:
    """One of the paper's experiments on the held-out scenes (running what it needs first); its section under --out/results."""
    from selfpose.evaluate.job import EXPERIMENTS

    if name not in EXPERIMENTS:
        raise UserError(f"unknown experiment {name!r}; choose one of {', '.join(EXPERIMENTS)}")
    _job(out, profile, cache).run_experiment(name)
    typer.echo(f"wrote {out / 'results' / (name + '.json')}; `selfpose report {out}` renders it")
