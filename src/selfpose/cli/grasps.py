"""``selfpose grasps``: the precomputed parallel-jaw grasps of catalog objects, drawn as in the paper's Fig. 7."""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path
from typing import Annotated

import numpy as np
import typer

from selfpose.cli.common import CacheOption, UserError

app = typer.Typer(help="Precomputed parallel-jaw grasps of catalog objects.", no_args_is_help=True)


@app.callback()
def grasps() -> None:
    """Precomputed parallel-jaw grasps of catalog objects (antipodal, Panda-hand collision-free)."""


@dataclass(frozen=True)
class GraspSheetStyle:
    """How :func:`grasp_sheet` draws: views on a ring around the object, glyphs coloured by quality.

    Attributes:
        azimuths_deg: one view per azimuth about the object's z axis, degrees.
        elevation_deg: height of the views above the object's xy plane, degrees.
        fov_deg: the views' field of view, degrees; each frames the object and every glyph.
        view_size: pixels per (square) view.
        title_height: pixels of the title strip.
        line_width: pixels.
        worst, best: sRGB colours of quality 0 and 1 (linearly blended between).
        background: sRGB colour behind the object.
    """

    azimuths_deg: tuple[float, ...] = (30.0, 150.0, 270.0)
    elevation_deg: float = 35.0
    fov_deg: float = 40.0
    view_size: int = 320
    title_height: int = 30
    line_width: int = 2
    worst: tuple[int, int, int] = (220, 40, 40)
    best: tuple[int, int, int] = (30, 170, 60)
    background: tuple[int, int, int] = (236, 236, 236)


def grasp_sheet(model, grasps, settings=None, style: GraspSheetStyle = GraspSheetStyle()):
    """The object rendered from ``style``'s views with a gripper glyph per grasp drawn over it; a PIL image."""
    from PIL import Image, ImageDraw, ImageFont

    from selfpose.geometry import intrinsics, invert, look_at, project, transform_points
    from selfpose.interaction.grasps import GraspSettings, gripper_segments
    from selfpose.render.renderer import Renderer

    segments = gripper_segments(grasps, settings or GraspSettings())  # (N, 4, 2, 3) object frame
    quality = np.array([g.quality for g in grasps])
    order = np.argsort(quality, kind="stable")  # the best drawn last, on top
    centre = 0.5 * (model.vertices.max(0) + model.vertices.min(0)).astype(np.float64)
    extent = np.concatenate([model.vertices.astype(np.float64), segments.reshape(-1, 3)])
    radius = float(np.linalg.norm(extent - centre, axis=1).max())
    half_fov = np.radians(style.fov_deg) / 2
    distance = radius / np.sin(half_fov)  # the bounding sphere just fits the view cone
    size = style.view_size
    f = 0.5 * size / np.tan(half_fov)
    K = intrinsics(f, f, (size - 1) / 2, (size - 1) / 2)
    best, worst = np.asarray(style.best, dtype=float), np.asarray(style.worst, dtype=float)

    sheet = Image.new("RGB", (size * len(style.azimuths_deg), style.title_height + size), "white")
    draw = ImageDraw.Draw(sheet)
    q_text = f", quality {quality.min():.2f}-{quality.max():.2f}" if len(grasps) else ""
    draw.text((8, 6), f"{model.name}: {len(grasps)} grasps{q_text}", fill="black", font=ImageFont.load_default(size=16))
    el = np.radians(style.elevation_deg)
    with Renderer(near=max(distance - radius, 1e-3) / 2, far=2 * (distance + radius)) as renderer:
        for col, az_deg in enumerate(style.azimuths_deg):
            az = np.radians(az_deg)
            eye = centre + distance * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
            T_cam_obj = invert(look_at(eye, centre))
            out = renderer.render(K, (size, size), [(model, T_cam_obj)])
            rgb = out.rgb.copy()
            rgb[out.mask == 0] = style.background
            view = Image.fromarray(rgb)
            pen = ImageDraw.Draw(view)
            for i in order:
                uv = project(K, transform_points(T_cam_obj, segments[i].reshape(-1, 3))).reshape(-1, 2, 2)
                colour = tuple(int(c) for c in np.round(worst + quality[i] * (best - worst)))
                for (u0, v0), (u1, v1) in uv:
                    pen.line([(u0, v0), (u1, v1)], fill=colour, width=style.line_width)
            sheet.paste(view, (col * size, style.title_height))
    return sheet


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
