"""``selfpose grasps``: the precomputed parallel-jaw grasps of catalog objects, drawn as in the paper's Fig. 7."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from selfpose.cli.common import CacheOption, UserError

app = typer.Typer(help="Precomputed parallel-jaw grasps of catalog objects.", no_args_is_help=True)


@app.callback()
def grasps() -> None:
    """Precomputed parallel-jaw grasps of catalog objects (antipodal, Panda-hand collision-free)."""


def grasp_sheet(model, grasps, settings=None):
    """The object from several views with a gripper glyph per grasp, coloured by quality (a PIL image)."""
    from selfpose.interaction.grasps import GraspSettings, gripper_segments
    from selfpose.render.glyph_sheet import glyph_sheet

    quality = np.array([g.quality for g in grasps])
    q_text = f", quality {quality.min():.2f}-{quality.max():.2f}" if len(grasps) else ""
    segments = gripper_segments(grasps, settings or GraspSettings()) if len(grasps) else np.zeros((0, 1, 2, 3))
    return glyph_sheet(model, segments, quality, f"{model.name}: {len(grasps)} grasps{q_text}")


@app.command("show")
def show(
    name: Annotated[str, typer.Argument(help="Catalog object.")],
    out: Annotated[Path | None, typer.Option("--out", help="PNG file to write (default: out/grasps-NAME.png).")] = None,
    count: Annotated[int, typer.Option("--count", help="Number of grasps to compute (cached) and draw.")] = 100,
    cache: CacheOption = None,
) -> None:
    """Compute (once, cached) and draw NAME's grasps on the model from several views into a PNG."""
    from selfpose.interaction.grasps import object_grasps
    from selfpose.objects.catalog import Catalog
    from selfpose.render.contact_sheet import save_png

    out = out if out is not None else Path("out") / f"grasps-{name}.png"
    if out.suffix.lower() != ".png":
        raise UserError(f"--out must end in .png, got {out}")
    if count < 1:
        raise UserError(f"--count must be at least 1, got {count}")
    model = Catalog(cache).get(name)
    found = object_grasps(model, count, cache_dir=cache)
    save_png(grasp_sheet(model, found), out)
    typer.echo(f"{model.name}: {len(found)} grasps")
    typer.echo(f"wrote {out}")
