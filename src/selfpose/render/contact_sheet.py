"""Pictures of catalog objects: one object from several views, or the whole catalog on one sheet."""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from selfpose.cache import atomic_write_bytes
from selfpose.geometry import intrinsics, invert, look_at
from selfpose.objects.model import ObjectModel
from selfpose.viewsphere import sphere_direction

BACKGROUND = (236, 236, 236)


def save_png(image: Image.Image, path: str | Path) -> Path:
    """Write ``image`` as PNG atomically, creating parent folders."""
    buf = io.BytesIO()
    image.save(buf, format="PNG")
    path = Path(path)
    atomic_write_bytes(path, buf.getvalue())
    return path


def view_pose(model: ObjectModel, azimuth_deg: float, elevation_deg: float, fov_deg: float) -> np.ndarray:
    """T_cam_obj (4, 4) of a camera on a sphere around the object's centre, framing its diameter."""
    distance = 0.6 * model.diameter / np.tan(np.radians(fov_deg) / 2)
    az, el = np.radians(azimuth_deg), np.radians(elevation_deg)
    centre = 0.5 * (model.vertices.max(0) + model.vertices.min(0)).astype(np.float64)
    return invert(look_at(centre + distance * sphere_direction(el, az), centre, up=(0.0, 0.0, 1.0)))


def render_views(
    model: ObjectModel,
    azimuths_deg: Sequence[float],
    elevation_deg: float = 25.0,
    size: int = 256,
    material: str = "catalog",
    renderer=None,
) -> list[np.ndarray]:
    """Render ``model`` from each azimuth on a background; returns (size, size, 3) uint8 images."""
    from selfpose.render.renderer import Renderer

    fov = 40.0
    f = 0.5 * size / np.tan(np.radians(fov) / 2)
    K = intrinsics(f, f, (size - 1) / 2, (size - 1) / 2)
    own = renderer is None
    renderer = renderer or Renderer()
    try:
        images = []
        for az in azimuths_deg:
            out = renderer.render(K, (size, size), [(model, view_pose(model, az, elevation_deg, fov))], material=material)
            rgb = out.rgb.copy()
            rgb[out.mask == 0] = BACKGROUND
            images.append(rgb)
        return images
    finally:
        if own:
            renderer.release()


def _font(size: int) -> ImageFont.ImageFont:
    return ImageFont.load_default(size=size)


def object_sheet(model: ObjectModel, view_size: int = 256, azimuths_deg: Sequence[float] = (30, 120, 210, 300)) -> Image.Image:
    """Catalog look (top row) and physical look (bottom row) of one object, with its facts as a title."""
    from selfpose.render.renderer import Renderer

    n = len(azimuths_deg)
    title_h, label_w = 56, 90
    sheet = Image.new("RGB", (label_w + n * view_size, title_h + 2 * view_size), "white")
    draw = ImageDraw.Draw(sheet)
    ext = " x ".join(f"{e * 1000:.0f}" for e in model.extents)  # the bitmap font has no ×
    draw.text((8, 6), model.name, fill="black", font=_font(22))
    facts = f"{ext} mm   {model.mass:.3f} kg   symmetry {model.symmetry.value}   {len(model.faces)} triangles   hash {model.short_hash}"
    draw.text((8, 34), facts, fill=(60, 60, 60), font=_font(13))
    renderer = Renderer()
    try:
        rows = [(material, model, material) for material in ("catalog", "physical")]
        sheet.paste(looks_sheet(rows, view_size, azimuths_deg, renderer=renderer, label_w=label_w), (0, title_h))
    finally:
        renderer.release()
    return sheet


def looks_sheet(rows: Sequence[tuple[str, ObjectModel, str]], view_size: int = 192, azimuths_deg: Sequence[float] = (30, 120, 210, 300),
                renderer=None, label_w: int = 110) -> Image.Image:
    """One row per (label, model, material) of ``rows``, each rendered from ``azimuths_deg``: an object's looks side by side."""
    n = len(azimuths_deg)
    sheet = Image.new("RGB", (label_w + n * view_size, len(rows) * view_size), "white")
    draw = ImageDraw.Draw(sheet)
    for row, (label, model, material) in enumerate(rows):
        y = row * view_size
        draw.text((8, y + view_size // 2 - 8), label, fill="black", font=_font(15))
        for col, rgb in enumerate(render_views(model, azimuths_deg, size=view_size, material=material, renderer=renderer)):
            sheet.paste(Image.fromarray(rgb), (label_w + col * view_size, y))
    return sheet


def catalog_sheet(
    models: Sequence[ObjectModel],
    material: str = "catalog",
    tile: int = 192,
    columns: int = 5,
    progress: bool = False,
) -> Image.Image:
    """All ``models`` on one grid, one tile each (azimuth 30°, elevation 25°), names underneath."""
    from tqdm import tqdm

    from selfpose.render.renderer import Renderer

    label_h = 22
    rows = max(1, -(-len(models) // columns))
    sheet = Image.new("RGB", (columns * tile, rows * (tile + label_h)), "white")
    draw = ImageDraw.Draw(sheet)
    renderer = Renderer()
    try:
        for i, model in enumerate(tqdm(models, desc=f"contact sheet ({material})", unit="obj", disable=not progress)):
            (rgb,) = render_views(model, [30.0], size=tile, material=material, renderer=renderer)
            x, y = (i % columns) * tile, (i // columns) * (tile + label_h)
            sheet.paste(Image.fromarray(rgb), (x, y))
            draw.text((x + 4, y + tile + 3), model.name, fill="black", font=_font(14))
    finally:
        renderer.release()
    return sheet
