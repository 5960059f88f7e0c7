"""``selfpose world``: look at the simulated Panda cell (a snapshot, a camera tour)."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError
from selfpose.collect.waypoints import DEFAULT_POLICY

app = typer.Typer(help="The simulated Panda cell: snapshots and camera tours.", no_args_is_help=True)

OutOption = Annotated[Path, typer.Option("--out", help="Output folder (created).")]
ObjectsOption = Annotated[int, typer.Option("--objects", help="Number of random catalog objects to put out.")]
SeedOption = Annotated[int, typer.Option("--seed", help="Seed of the world and of the object layout.")]
NamesOption = Annotated[
    list[str] | None,
    typer.Option("--name", help="Put out this object (repeatable); overrides --objects."),
]
WidthOption = Annotated[int, typer.Option("--width", help="Image width in pixels (4:3; 640, 320 or 160).")]
NoiselessOption = Annotated[bool, typer.Option("--noiseless", help="Perfect sensor and calibration.")]


def _config(seed: int, width: int, noiseless: bool):
    from selfpose.world.config import WorldConfig
    from selfpose.world.config import noiseless as make_noiseless

    if width % 4 or width < 16:
        raise UserError(f"--width must be a multiple of 4 of at least 16, got {width}")
    try:
        config = WorldConfig(seed=seed).with_resolution(width, width * 3 // 4)
    except ValueError as e:
        raise UserError(str(e)) from e
    return make_noiseless(config) if noiseless else config


def _check(objects: int, out: Path) -> None:
    if objects < 1:
        raise UserError(f"--objects must be at least 1, got {objects}")
    if out.exists() and not out.is_dir():
        raise UserError(f"--out {out} exists and is not a folder")


@app.command()
def snapshot(
    out: OutOption,
    objects: ObjectsOption = 5,
    seed: SeedOption = 0,
    name: NamesOption = None,
    width: WidthOption = 640,
    elevation: Annotated[float, typer.Option(help="Camera elevation above the table, degrees.")] = DEFAULT_POLICY.elevation_deg,
    azimuth: Annotated[float, typer.Option(help="Camera azimuth about the workspace, degrees (180 = robot side).")] = DEFAULT_POLICY.azimuth_deg,
    distance: Annotated[float, typer.Option(help="Camera distance to the workspace centre, metres.")] = DEFAULT_POLICY.distance_m,
    noiseless: NoiselessOption = False,
    cache: CacheOption = None,
) -> None:
    """Put objects out in clutter, take one RGB-D frame, save RGB, depth and true outlines under --out."""
    from selfpose.world.tour import snapshot as take_snapshot

    _check(objects, out)
    result = take_snapshot(out, objects=objects, seed=seed, names=name or None, elevation_deg=elevation,
                           azimuth_deg=azimuth, distance=distance, target_height_m=DEFAULT_POLICY.target_height_m, config=_config(seed, width, noiseless),
                           cache_dir=cache)
    typer.echo(f"objects: {', '.join(result.names)}")
    for kind, path in result.frames[0].items():
        typer.echo(f"wrote {path} ({kind})")


@app.command()
def tour(
    out: OutOption,
    objects: ObjectsOption = 5,
    seed: SeedOption = 0,
    name: NamesOption = None,
    count: Annotated[int, typer.Option(help="Number of way points on the ring.")] = 8,
    elevation: Annotated[float, typer.Option(help="Ring elevation above the table, degrees.")] = DEFAULT_POLICY.elevation_deg,
    distance: Annotated[float, typer.Option(help="Camera distance to the workspace centre, metres.")] = DEFAULT_POLICY.distance_m,
    azimuth_start: Annotated[float, typer.Option(help="First way point's azimuth, degrees.")] = 90.0,
    azimuth_end: Annotated[float, typer.Option(help="Last way point's azimuth, degrees (start + 360 = full ring).")] = 270.0,
    width: WidthOption = 640,
    noiseless: NoiselessOption = False,
    cache: CacheOption = None,
) -> None:
    """Move the wrist camera through a ring of way points around the clutter and save every frame."""
    from selfpose.world.tour import run_tour

    _check(objects, out)
    if count < 1:
        raise UserError(f"--count must be at least 1, got {count}")
    result = run_tour(out, objects=objects, seed=seed, names=name or None, count=count, elevation_deg=elevation,
                      distance=distance, target_height_m=DEFAULT_POLICY.target_height_m, azimuth_range_deg=(azimuth_start, azimuth_end),
                      config=_config(seed, width, noiseless), cache_dir=cache)
    typer.echo(f"objects: {', '.join(result.names)}")
    if result.skipped:
        typer.echo(f"skipped unreachable way points at azimuths {result.skipped} deg")
    typer.echo(f"wrote {len(result.frames)} frames under {result.out}; overview {result.sheet}")
