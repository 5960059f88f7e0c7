"""``selfpose demo``: run the main job with what exists of the loop so far."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError

PROFILES = ("quick", "paper")


def demo(
    profile: Annotated[str, typer.Option(help="quick (minutes on a laptop CPU) or paper (full sizes).")] = "quick",
    out: Annotated[Path, typer.Option("--out", help="Output folder.")] = Path("out"),
    cache: CacheOption = None,
) -> None:
    """Build the catalog, render its contact sheet, tour the simulated world; results under --out."""
    from selfpose.objects.catalog import Catalog
    from selfpose.render.contact_sheet import catalog_sheet, save_png

    if profile not in PROFILES:
        raise UserError(f"--profile must be one of {', '.join(PROFILES)}; got {profile!r}")
    out.mkdir(parents=True, exist_ok=True)
    catalog = Catalog(cache)
    models = catalog.build_all(progress=True)
    sheet = out / "catalog.png"
    save_png(catalog_sheet(models, progress=True), sheet)
    typer.echo(f"wrote {sheet}")
    physical = out / "catalog_physical.png"
    save_png(catalog_sheet(models, material="physical", progress=True), physical)
    typer.echo(f"wrote {physical} (what the simulated world shows)")
