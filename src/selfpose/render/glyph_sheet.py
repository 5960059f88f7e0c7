"""Line glyphs drawn over rendered views of an object: grasps on a model (the paper's Fig. 7), or any 3-D segments.

The render layer knows nothing of grasps: the caller hands it segments in the
object frame and a value in [0, 1] per glyph (its colour, worst to best).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from PIL import Image, ImageDraw, ImageFont

from selfpose.geometry import intrinsics, invert, look_at, project, transform_points
from selfpose.objects.model import ObjectModel
from selfpose.render.renderer import Renderer
from selfpose.viewsphere import sphere_direction


@dataclass(frozen=True)
class GlyphSheetStyle:
    """How :func:`glyph_sheet` draws: views on a ring around the object, glyphs coloured by their value.

    Attributes:
        azimuths_deg: one view per azimuth about the object's z axis, degrees.
        elevation_deg: height of the views above the object's xy plane, degrees.
        fov_deg: the views' field of view, degrees; each frames the object and every glyph.
        view_size: pixels per (square) view.
        title_height: pixels of the title strip.
        line_width: pixels.
        worst, best: sRGB colours of value 0 and 1 (linearly blended between).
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


def glyph_sheet(model: ObjectModel, segments: np.ndarray, values: np.ndarray, title: str, style: GlyphSheetStyle = GlyphSheetStyle()) -> Image.Image:
    """``model`` rendered from ``style``'s views with glyphs drawn over it; a PIL image with ``title`` on top.

    ``segments`` (N, S, 2, 3): N glyphs of S line segments each, end points in the
    object frame, metres; ``values`` (N,) in [0, 1] colour them (the highest drawn last).
    """
    segments = np.asarray(segments, dtype=np.float64).reshape(len(values), -1, 2, 3)
    quality = np.asarray(values, dtype=np.float64)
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
    draw.text((8, 6), title, fill="black", font=ImageFont.load_default(size=16))
    el = np.radians(style.elevation_deg)
    with Renderer(near=max(distance - radius, 1e-3) / 2, far=2 * (distance + radius)) as renderer:
        for col, az_deg in enumerate(style.azimuths_deg):
            az = np.radians(az_deg)
            T_cam_obj = invert(look_at(centre + distance * sphere_direction(el, az), centre))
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
