"""Procedural textures for the YCB proxies, painted with numpy and Pillow.

A texture is an (H, W, 3) uint8 sRGB image sampled with the mesh's UVs (v up).
Each mesh part owns a :class:`~selfpose.objects.shapes.UVRect` of the atlas; the
painters here fill those same rectangles, so a label painted upright in a box
face's rectangle reads upright on the box.

Everything is deterministic: randomness comes from :func:`rng_for`, seeded by
the object's name, and nothing depends on time or global state.

The designs are made up (invented brand words), but follow the real objects'
colour schemes and layouts closely enough to recognise them, and put distinct
content on each side so asymmetric objects look asymmetric.
"""

from __future__ import annotations

import colorsys
import hashlib
from collections.abc import Callable, Sequence

import numpy as np
from PIL import Image, ImageDraw, ImageFilter, ImageFont

from selfpose.objects.shapes import UNIT_RECT, UVRect

Color = tuple[int, int, int]

WHITE: Color = (245, 245, 242)
BLACK: Color = (22, 22, 24)
STEEL: Color = (178, 180, 184)


def rng_for(name: str, purpose: str = "") -> np.random.Generator:
    """A generator seeded from ``name`` and ``purpose`` only (stable across runs and machines)."""
    digest = hashlib.sha256(f"{name}/{purpose}".encode()).digest()
    return np.random.default_rng(int.from_bytes(digest[:8], "little"))


def shift_color(color: Color, hue_deg: float = 0.0, sat: float = 1.0, val: float = 1.0) -> Color:
    """``color`` with its hue rotated by ``hue_deg`` and saturation and value scaled."""
    h, s, v = colorsys.rgb_to_hsv(*(c / 255.0 for c in color))
    r, g, b = colorsys.hsv_to_rgb((h + hue_deg / 360.0) % 1.0, min(1.0, s * sat), min(1.0, v * val))
    return (round(r * 255), round(g * 255), round(b * 255))


# ---------------------------------------------------------------------------------------------
# Canvas
# ---------------------------------------------------------------------------------------------


class Canvas:
    """A texture being painted; all coordinates are UV rectangles (v up), never pixels.

    Relative positions inside a rectangle use (x, y) in [0, 1] with y up, so a
    design reads the same wherever the rectangle lies in the atlas.
    """

    def __init__(self, size: int, background: Color = WHITE):
        self.size = int(size)
        self.image = Image.new("RGB", (self.size, self.size), background)
        self.draw = ImageDraw.Draw(self.image)

    # -- coordinates -----------------------------------------------------------------------
    def px(self, rect: UVRect) -> tuple[float, float, float, float]:
        """Pixel box (left, top, right, bottom) of a UV rectangle."""
        s = self.size
        return rect.u0 * s, (1.0 - rect.v1) * s, rect.u1 * s, (1.0 - rect.v0) * s

    @staticmethod
    def rel(rect: UVRect, x0: float, y0: float, x1: float, y1: float) -> UVRect:
        """The part of ``rect`` between relative (x0, y0) and (x1, y1), y up."""
        return rect.sub(UVRect(x0, y0, x1, y1))

    def _pts(self, rect: UVRect, pts: Sequence[tuple[float, float]]) -> list[tuple[float, float]]:
        x0, y0, x1, y1 = self.px(rect)
        return [(x0 + px * (x1 - x0), y1 - py * (y1 - y0)) for px, py in pts]

    # -- shapes ------------------------------------------------------------------------------
    def fill(self, rect: UVRect, color: Color, bleed: int = 0) -> None:
        """Fill ``rect``; ``bleed`` pixels beyond its border keep filtered lookups at the edge clean."""
        x0, y0, x1, y1 = self.px(rect)
        a, b = round(x0) - bleed, round(y0) - bleed
        c, d = max(round(x1) + bleed - 1, a), max(round(y1) + bleed - 1, b)
        self.draw.rectangle([a, b, c, d], fill=color)

    def rect(self, rect: UVRect, x0, y0, x1, y1, color: Color, outline: Color | None = None, width: int = 0):
        self.fill(self.rel(rect, x0, y0, x1, y1), color)
        if outline is not None:
            a, b, c, d = (round(x) for x in self.px(self.rel(rect, x0, y0, x1, y1)))
            self.draw.rectangle([a, b, max(c - 1, a), max(d - 1, b)], outline=outline, width=width)

    def ellipse(self, rect: UVRect, cx, cy, rx, ry, color: Color, outline: Color | None = None, width: int = 0):
        """Ellipse at relative centre (cx, cy) with relative radii (rx, ry)."""
        a, b, c, d = self.px(self.rel(rect, cx - rx, cy - ry, cx + rx, cy + ry))
        self.draw.ellipse([a, b, c, d], fill=color, outline=outline, width=width)

    def polygon(self, rect: UVRect, pts: Sequence[tuple[float, float]], color: Color) -> None:
        self.draw.polygon(self._pts(rect, pts), fill=color)

    def line(self, rect: UVRect, pts: Sequence[tuple[float, float]], color: Color, width: int) -> None:
        self.draw.line(self._pts(rect, pts), fill=color, width=width)

    def hband(self, rect: UVRect, y0: float, y1: float, color: Color) -> None:
        """A full-width band of ``rect`` between relative heights y0 and y1 (bleeding sideways)."""
        a, b, c, d = (round(x) for x in self.px(self.rel(rect, 0, y0, 1, y1)))
        self.draw.rectangle([a - 2, b, c + 1, max(d - 1, b)], fill=color)

    def text(
        self,
        rect: UVRect,
        text: str,
        color: Color,
        box: tuple[float, float, float, float] = (0.05, 0.05, 0.95, 0.95),
        rotate: int = 0,
        bold: float = 0.0,
        outline: Color | None = None,
        outline_width: float = 0.0,
    ) -> None:
        """Write ``text`` as large as fits the relative ``box`` of ``rect``, centred.

        rotate: 0, 90 (reads bottom to top) or 270 (top to bottom). bold: extra stroke
        as a fraction of the font size. outline: a contrasting rim of ``outline_width``.
        """
        x0, y0, x1, y1 = self.px(self.rel(rect, *box))
        bw, bh = x1 - x0, y1 - y0
        if rotate in (90, 270):
            bw, bh = bh, bw
        if bw < 2 or bh < 2:
            return
        probe = 100
        stroke_frac = bold + outline_width
        font = ImageFont.load_default(size=probe)
        l, t, r, b = font.getbbox(text, stroke_width=int(round(stroke_frac * probe)))
        scale = min(bw / max(r - l, 1), bh / max(b - t, 1))
        fs = max(6, int(probe * scale))
        font = ImageFont.load_default(size=fs)
        sw_fill = int(round(bold * fs))
        sw_all = int(round(stroke_frac * fs))
        l, t, r, b = font.getbbox(text, stroke_width=sw_all)
        w, h = r - l + 2, b - t + 2
        layers = []
        for sw in ([sw_all] if outline is not None and outline_width > 0 else []) + [sw_fill]:
            mask = Image.new("L", (w, h), 0)
            ImageDraw.Draw(mask).text((1 - l, 1 - t), text, font=font, fill=255, stroke_width=sw, stroke_fill=255)
            if rotate == 90:
                mask = mask.transpose(Image.Transpose.ROTATE_90)
            elif rotate == 270:
                mask = mask.transpose(Image.Transpose.ROTATE_270)
            layers.append(mask)
        mw, mh = layers[0].size
        ox = int(round((x0 + x1) / 2 - mw / 2))
        oy = int(round((y0 + y1) / 2 - mh / 2))
        colors = ([outline] if len(layers) == 2 else []) + [color]
        for mask, c in zip(layers, colors):
            self.image.paste(Image.new("RGB", mask.size, c), (ox, oy), mask)

    def lines_of_text(self, rect: UVRect, n: int, color: Color, x0=0.1, x1=0.9, y0=0.1, y1=0.9, rng=None):
        """Rows of small grey bars standing in for fine print (nutrition facts, ingredients)."""
        rng = rng or np.random.default_rng(0)
        for i in range(n):
            y = y1 - (i + 0.5) * (y1 - y0) / n
            length = x0 + (x1 - x0) * float(rng.uniform(0.55, 1.0))
            self.rect(rect, x0, y - 0.3 * (y1 - y0) / n, length, y + 0.3 * (y1 - y0) / n, color)

    def barcode(self, rect: UVRect, x0, y0, x1, y1, rng: np.random.Generator) -> None:
        self.rect(rect, x0, y0, x1, y1, WHITE)
        xs = np.cumsum(rng.uniform(0.5, 2.0, 40))
        xs = xs / xs[-1]
        for i in range(0, 38, 2):
            a = x0 + (x1 - x0) * (0.06 + 0.88 * xs[i])
            b = x0 + (x1 - x0) * (0.06 + 0.88 * xs[i + 1])
            self.rect(rect, a, y0 + 0.18 * (y1 - y0), b, y1 - 0.06 * (y1 - y0), BLACK)

    def array(self) -> np.ndarray:
        return np.asarray(self.image, dtype=np.uint8).copy()


# ---------------------------------------------------------------------------------------------
# Noise and scan-like appearance
# ---------------------------------------------------------------------------------------------


def smooth_noise(rng: np.random.Generator, size: int, cells: int) -> np.ndarray:
    """(size, size) band-limited noise, roughly zero mean and unit std, from a cells × cells grid."""
    grid = rng.standard_normal((cells + 3, cells + 3)).astype(np.float32)
    img = Image.fromarray(grid, mode="F").resize((size, size), Image.Resampling.BICUBIC)
    a = np.asarray(img, dtype=np.float32)
    return (a - a.mean()) / max(float(a.std()), 1e-6)


def add_grain(tex: np.ndarray, rng: np.random.Generator, amount: float = 0.015, cells: int = 64) -> np.ndarray:
    """Multiply by gentle low-frequency variation (print unevenness, cardboard, plastic)."""
    n = smooth_noise(rng, tex.shape[0], cells)
    out = tex.astype(np.float32) * (1.0 + amount * n[..., None])
    return np.clip(out, 0, 255).astype(np.uint8)


def scan_texture(base: Color, size: int, rng: np.random.Generator, hue_deg: float = 4.0) -> np.ndarray:
    """What a photogrammetry scan bakes into a plain object's texture.

    Base colour with a small hue offset, large soft shading variation (baked
    ambient light), darker and lighter blotches, and fine sensor grain.
    """
    c = np.array(shift_color(base, hue_deg, 0.92, 0.97), dtype=np.float32)
    shade = 0.10 * smooth_noise(rng, size, 4) + 0.06 * smooth_noise(rng, size, 12)
    blotch = smooth_noise(rng, size, 20)
    blotch = np.where(blotch > 1.3, -(blotch - 1.3) * 0.22, 0.0) + np.where(blotch < -1.6, (-1.6 - blotch) * 0.12, 0.0)
    grain = 0.025 * rng.standard_normal((size, size)).astype(np.float32)
    tint = smooth_noise(rng, size, 6)[..., None] * np.array([0.03, -0.01, -0.03], dtype=np.float32)
    img = c[None, None, :] * (1.0 + shade + blotch + grain)[..., None] * (1.0 + tint)
    img = Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)).filter(ImageFilter.GaussianBlur(0.6))
    return np.asarray(img, dtype=np.uint8).copy()


def uniform_texture(color: Color, size: int = 64) -> np.ndarray:
    """A featureless colour: how a plain object looks to the world's camera."""
    return np.tile(np.array(color, dtype=np.uint8), (size, size, 1))


# ---------------------------------------------------------------------------------------------
# Building blocks shared by several designs
# ---------------------------------------------------------------------------------------------


def paint_faces(canvas: Canvas, layout: dict[str, UVRect], painters: dict[str, Callable[[Canvas, UVRect], None]],
                background: Color) -> None:
    """Fill every box face with ``background`` (with bleed), then run its painter if it has one."""
    for rect in layout.values():
        canvas.fill(rect, background, bleed=3)
    for name, rect in layout.items():
        if name in painters:
            painters[name](canvas, rect)


def metal_end(canvas: Canvas, rect: UVRect, color: Color = STEEL, rings: int = 4) -> None:
    """A can end seen through a revolve chart (v = radius): concentric grooves are horizontal bands."""
    canvas.fill(rect, color, bleed=3)
    dark = shift_color(color, 0, 1.0, 0.8)
    for k in range(rings):
        y = (k + 0.6) / (rings + 0.5)
        canvas.hband(rect, y, y + 0.05, dark)


def nutrition_panel(canvas: Canvas, rect: UVRect, box, rng, title: str = "Nutrition Facts") -> None:
    x0, y0, x1, y1 = box
    canvas.rect(rect, x0, y0, x1, y1, WHITE, outline=BLACK, width=2)
    canvas.text(rect, title, BLACK, (x0 + 0.03, y1 - 0.1 * (y1 - y0), x1 - 0.03, y1 - 0.01 * (y1 - y0)), bold=0.03)
    canvas.lines_of_text(rect, 10, (90, 90, 90), x0 + 0.05, x1 - 0.05, y0 + 0.05 * (y1 - y0), y1 - 0.14 * (y1 - y0), rng)


def product_picture(canvas: Canvas, rect: UVRect, cx, cy, r, color: Color, rim: Color, rng, crumbs: Color | None = None):
    """A round 'serving suggestion' picture (a plate or bowl of the product)."""
    canvas.ellipse(rect, cx, cy, r * 1.15, r * 0.75, rim)
    canvas.ellipse(rect, cx, cy + 0.01, r, r * 0.62, color)
    if crumbs is not None:
        for _ in range(12):
            dx, dy = rng.uniform(-0.7, 0.7, 2)
            canvas.ellipse(rect, cx + dx * r, cy + dy * r * 0.5, r * 0.08, r * 0.05, crumbs)


# ---------------------------------------------------------------------------------------------
# Box designs: layouts come from shapes.box_uv_layout; fronts face +x
# ---------------------------------------------------------------------------------------------


def cracker_box(layout: dict[str, UVRect], size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    red, yellow, orange = (200, 28, 32), (255, 214, 0), (232, 150, 40)
    cv = Canvas(size, red)

    def front(c: Canvas, r: UVRect):
        c.rect(r, 0, 0.80, 1, 0.98, yellow)
        c.text(r, "SNAPPY", red, (0.1, 0.82, 0.9, 0.96), bold=0.05)
        c.text(r, "CRACKERS", yellow, (0.04, 0.62, 0.96, 0.78), bold=0.06, outline=BLACK, outline_width=0.04)
        c.text(r, "BAKED WITH REAL CHEESE", WHITE, (0.1, 0.55, 0.9, 0.61), bold=0.02)
        for i in range(3):  # a pile of square crackers
            for j in range(3):
                x, y = 0.18 + 0.22 * i + 0.04 * j, 0.12 + 0.12 * j
                c.rect(r, x, y, x + 0.2, y + 0.14, orange, outline=(160, 90, 20), width=2)
                for k in range(3):
                    c.ellipse(r, x + 0.05 + 0.05 * k, y + 0.07, 0.008, 0.006, (150, 80, 20))
        c.rect(r, 0.7, 0.02, 0.97, 0.1, WHITE)
        c.text(r, "NET WT 13.7 OZ", BLACK, (0.71, 0.03, 0.96, 0.09))

    def back(c: Canvas, r: UVRect):
        c.text(r, "SNAPPY", yellow, (0.1, 0.85, 0.9, 0.96), bold=0.04)
        nutrition_panel(c, r, (0.08, 0.15, 0.55, 0.78), rng)
        c.rect(r, 0.6, 0.4, 0.94, 0.78, yellow)
        c.text(r, "TRY IT", red, (0.62, 0.6, 0.92, 0.75), bold=0.05)
        c.text(r, "WITH SOUP", red, (0.62, 0.44, 0.92, 0.56))
        c.barcode(r, 0.62, 0.05, 0.92, 0.2, rng)

    def side(label: str, panel: bool):
        def paint(c: Canvas, r: UVRect):
            c.rect(r, 0, 0.0, 1, 0.08, yellow)
            c.text(r, label, yellow, (0.1, 0.2, 0.9, 0.95), rotate=90, bold=0.05)
            if panel:
                c.rect(r, 0.1, 0.02, 0.9, 0.18, WHITE)
                c.lines_of_text(r, 5, (90, 90, 90), 0.15, 0.85, 0.03, 0.17, rng)
        return paint

    def top(c: Canvas, r: UVRect):
        c.text(r, "SNAPPY CRACKERS", yellow, (0.05, 0.3, 0.95, 0.7), bold=0.04)

    paint_faces(cv, layout, {"+x": front, "-x": back, "+y": side("CRACKERS", True), "-y": side("SNAPPY", False),
                             "+z": top}, red)
    return add_grain(cv.array(), rng, 0.012)


def sugar_box(layout: dict[str, UVRect], size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    yellow, blue, red = (250, 208, 40), (24, 50, 130), (205, 30, 40)
    cv = Canvas(size, WHITE)

    def front(c: Canvas, r: UVRect):
        c.rect(r, 0, 0, 1, 0.45, yellow)
        c.text(r, "CRYSTAL", blue, (0.08, 0.84, 0.92, 0.96), bold=0.04)
        c.text(r, "SUGAR", red, (0.04, 0.58, 0.96, 0.8), bold=0.08)
        c.text(r, "PURE CANE", blue, (0.15, 0.48, 0.85, 0.56), bold=0.03)
        c.ellipse(r, 0.5, 0.25, 0.3, 0.12, WHITE)
        c.text(r, "GRANULATED", blue, (0.25, 0.2, 0.75, 0.3))
        c.text(r, "2 LB", blue, (0.35, 0.03, 0.65, 0.12), bold=0.04)

    def back(c: Canvas, r: UVRect):
        c.rect(r, 0, 0.0, 1, 0.12, yellow)
        c.text(r, "CRYSTAL", blue, (0.1, 0.86, 0.9, 0.96), bold=0.04)
        nutrition_panel(c, r, (0.1, 0.3, 0.9, 0.82), rng)
        c.barcode(r, 0.3, 0.14, 0.7, 0.26, rng)

    def side(c: Canvas, r: UVRect):
        c.rect(r, 0, 0, 1, 0.45, yellow)
        c.text(r, "SUGAR", red, (0.1, 0.5, 0.9, 0.95), rotate=90, bold=0.06)
        c.text(r, "CRYSTAL", blue, (0.1, 0.05, 0.9, 0.4), rotate=90, bold=0.04)

    def side2(c: Canvas, r: UVRect):
        c.rect(r, 0, 0, 1, 0.45, yellow)
        c.lines_of_text(r, 12, (80, 80, 110), 0.15, 0.85, 0.5, 0.95, rng)
        c.text(r, "RECIPES", blue, (0.1, 0.05, 0.9, 0.4), rotate=270, bold=0.04)

    def top(c: Canvas, r: UVRect):
        c.rect(r, 0, 0, 1, 1, blue)
        c.text(r, "OPEN HERE", WHITE, (0.1, 0.3, 0.9, 0.7), bold=0.03)

    paint_faces(cv, layout, {"+x": front, "-x": back, "+y": side, "-y": side2, "+z": top}, WHITE)
    return add_grain(cv.array(), rng, 0.012)


def pudding_box(layout: dict[str, UVRect], size: int, name: str, redesigned: bool) -> np.ndarray:
    """Chocolate pudding box; ``redesigned`` is the newer print the world's physical box carries."""
    rng = rng_for(name, "texture-new" if redesigned else "texture")
    brown, dark, cream, red, blue = (112, 62, 30), (60, 30, 14), (240, 228, 200), (210, 30, 40), (30, 80, 170)
    if not redesigned:
        cv = Canvas(size, brown)

        def front(c: Canvas, r: UVRect):
            c.rect(r, 0.08, 0.76, 0.92, 0.96, red, outline=WHITE, width=3)
            c.text(r, "JIGGLO", WHITE, (0.12, 0.78, 0.88, 0.94), bold=0.06)
            c.text(r, "PUDDING", cream, (0.05, 0.6, 0.95, 0.73), bold=0.05)
            c.text(r, "CHOCOLATE", (250, 200, 120), (0.15, 0.5, 0.85, 0.58), bold=0.03)
            product_picture(c, r, 0.5, 0.25, 0.3, dark, WHITE, rng, crumbs=(150, 90, 50))
            c.rect(r, 0.0, 0.0, 1.0, 0.06, blue)

        def back(c: Canvas, r: UVRect):
            nutrition_panel(c, r, (0.08, 0.2, 0.92, 0.9), rng)
            c.barcode(r, 0.25, 0.03, 0.75, 0.16, rng)

        painters = {"+x": front, "-x": back,
                    "+y": lambda c, r: c.text(r, "PUDDING", cream, (0.15, 0.1, 0.85, 0.9), rotate=90, bold=0.04),
                    "-y": lambda c, r: c.text(r, "JIGGLO", red, (0.15, 0.1, 0.85, 0.9), rotate=270, bold=0.04),
                    "+z": lambda c, r: c.text(r, "INSTANT", cream, (0.1, 0.2, 0.9, 0.8))}
        paint_faces(cv, layout, painters, brown)
    else:
        purple, gold = (96, 40, 120), (238, 186, 60)
        cv = Canvas(size, cream)

        def front(c: Canvas, r: UVRect):
            c.rect(r, 0, 0, 1, 0.42, purple)
            c.text(r, "PUDDING", purple, (0.05, 0.78, 0.95, 0.95), bold=0.05)
            c.rect(r, 0.25, 0.62, 0.75, 0.74, red)
            c.text(r, "JIGGLO", WHITE, (0.28, 0.63, 0.72, 0.73), bold=0.05)
            product_picture(c, r, 0.5, 0.25, 0.22, brown, gold, rng)
            c.text(r, "NEW RECIPE", gold, (0.1, 0.45, 0.9, 0.58), bold=0.04)

        def back(c: Canvas, r: UVRect):
            c.rect(r, 0, 0.85, 1, 1, purple)
            nutrition_panel(c, r, (0.1, 0.25, 0.6, 0.8), rng)
            c.barcode(r, 0.62, 0.25, 0.92, 0.45, rng)

        painters = {"+x": front, "-x": back,
                    "+y": lambda c, r: (c.rect(r, 0, 0, 1, 0.5, purple),
                                        c.text(r, "NEW", gold, (0.1, 0.1, 0.9, 0.45), rotate=270, bold=0.04)),
                    "-y": lambda c, r: c.text(r, "PUDDING", purple, (0.15, 0.1, 0.85, 0.9), rotate=90, bold=0.04),
                    "+z": lambda c, r: c.fill(r, purple)}
        paint_faces(cv, layout, painters, cream)
    return add_grain(cv.array(), rng, 0.012)


def gelatin_box(layout: dict[str, UVRect], size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    red, pink, green = (214, 28, 52), (250, 150, 170), (40, 140, 60)
    cv = Canvas(size, red)

    def front(c: Canvas, r: UVRect):
        c.rect(r, 0.06, 0.78, 0.94, 0.96, WHITE)
        c.text(r, "JIGGLO", red, (0.1, 0.8, 0.9, 0.94), bold=0.06)
        c.text(r, "GELATIN", WHITE, (0.05, 0.6, 0.95, 0.74), bold=0.05)
        c.text(r, "STRAWBERRY", pink, (0.1, 0.5, 0.9, 0.58), bold=0.03)
        for x, y in [(0.3, 0.28), (0.55, 0.22), (0.72, 0.33)]:
            c.ellipse(r, x, y, 0.12, 0.1, (180, 10, 30), outline=(120, 0, 20), width=2)
            c.polygon(r, [(x - 0.06, y + 0.08), (x, y + 0.14), (x + 0.06, y + 0.08)], green)
        c.rect(r, 0, 0, 1, 0.06, WHITE)

    def back(c: Canvas, r: UVRect):
        nutrition_panel(c, r, (0.08, 0.25, 0.92, 0.9), rng)
        c.barcode(r, 0.25, 0.04, 0.75, 0.18, rng)

    painters = {"+x": front, "-x": back,
                "+y": lambda c, r: c.text(r, "GELATIN", WHITE, (0.15, 0.1, 0.85, 0.9), rotate=90, bold=0.04),
                "-y": lambda c, r: c.lines_of_text(r, 10, (250, 200, 200), 0.2, 0.8, 0.1, 0.9, rng),
                "+z": lambda c, r: c.text(r, "JIGGLO", WHITE, (0.1, 0.2, 0.9, 0.8), bold=0.04)}
    paint_faces(cv, layout, painters, red)
    return add_grain(cv.array(), rng, 0.012)


# ---------------------------------------------------------------------------------------------
# Cans and bottles: revolve charts (u around from +x counter-clockwise, v up the profile).
# The label's front is at u = 0.5, i.e. facing −x.
# ---------------------------------------------------------------------------------------------


def master_chef_can(chart: UVRect, band: tuple[float, float], size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    blue, navy, gold = (20, 80, 170), (12, 30, 80), (220, 170, 60)
    cv = Canvas(size, STEEL)
    metal_end(cv, chart.vband(0.0, band[0]))
    cv.fill(chart.vband(band[1], 1.0), navy, bleed=3)  # plastic lid
    cv.hband(chart.vband(band[1], 1.0), 0.0, 0.15, shift_color(navy, 0, 1, 1.4))
    lab = chart.vband(*band)
    cv.fill(lab, blue, bleed=2)
    cv.hband(lab, 0.0, 0.08, navy)
    cv.hband(lab, 0.92, 1.0, navy)
    cv.hband(lab, 0.86, 0.9, gold)
    cv.text(lab, "BREWMASTER", WHITE, (0.3, 0.66, 0.7, 0.8), bold=0.05)
    cv.text(lab, "COFFEE", gold, (0.3, 0.4, 0.7, 0.62), bold=0.07, outline=navy, outline_width=0.03)
    cv.text(lab, "MEDIUM ROAST", WHITE, (0.35, 0.26, 0.65, 0.34), bold=0.02)
    cv.ellipse(lab, 0.12, 0.5, 0.07, 0.2, gold)  # an emblem on one side, the panel on the other
    cv.text(lab, "100%", navy, (0.07, 0.45, 0.17, 0.55), bold=0.04)
    cv.rect(lab, 0.78, 0.2, 0.95, 0.8, WHITE)
    cv.lines_of_text(lab, 9, (90, 90, 110), 0.8, 0.93, 0.35, 0.78, rng)
    cv.barcode(lab, 0.81, 0.22, 0.92, 0.33, rng)
    return add_grain(cv.array(), rng, 0.012)


def tomato_soup_can(chart: UVRect, band: tuple[float, float], size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    red, gold = (196, 22, 30), (212, 170, 60)
    cv = Canvas(size, STEEL)
    metal_end(cv, chart.vband(0.0, band[0]))
    metal_end(cv, chart.vband(band[1], 1.0))
    lab = chart.vband(*band)
    cv.fill(lab, WHITE, bleed=2)
    cv.hband(lab, 0.52, 1.0, red)
    cv.hband(lab, 0.0, 0.06, red)
    cv.text(lab, "Hearth's", WHITE, (0.3, 0.66, 0.7, 0.95), bold=0.05)
    cv.text(lab, "TOMATO", red, (0.28, 0.28, 0.72, 0.48), bold=0.05)
    cv.text(lab, "SOUP", BLACK, (0.36, 0.1, 0.64, 0.26), bold=0.05)
    cv.ellipse(lab, 0.5, 0.52, 0.05, 0.09, gold, outline=(150, 110, 20), width=2)
    cv.rect(lab, 0.82, 0.1, 0.97, 0.45, WHITE, outline=BLACK, width=1)
    cv.lines_of_text(lab, 6, (90, 90, 90), 0.84, 0.95, 0.12, 0.43, rng)
    cv.text(lab, "CONDENSED", gold, (0.02, 0.7, 0.2, 0.85), bold=0.02)
    return add_grain(cv.array(), rng, 0.01)


def tuna_fish_can(chart: UVRect, band: tuple[float, float], size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    blue, yellow = (20, 70, 160), (250, 200, 30)
    cv = Canvas(size, STEEL)
    metal_end(cv, chart.vband(0.0, band[0]), rings=3)
    top = chart.vband(band[1], 1.0)
    metal_end(cv, top, rings=5)
    cv.rect(top, 0.45, 0.55, 0.6, 0.75, shift_color(STEEL, 0, 1, 0.7))  # the pull ring, on one side
    lab = chart.vband(*band)
    cv.fill(lab, blue, bleed=2)
    cv.hband(lab, 0.0, 0.18, yellow)
    cv.hband(lab, 0.82, 1.0, yellow)
    cv.text(lab, "TUNA", WHITE, (0.36, 0.22, 0.64, 0.78), bold=0.06)
    cv.text(lab, "OCEANA", yellow, (0.08, 0.3, 0.3, 0.7), bold=0.04)
    cv.text(lab, "CHUNK LIGHT", WHITE, (0.7, 0.3, 0.95, 0.7), bold=0.02)
    return add_grain(cv.array(), rng, 0.01)


def potted_meat_can(chart: UVRect, band: tuple[float, float], size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    blue, yellow, red = (24, 60, 150), (250, 205, 40), (200, 30, 30)
    cv = Canvas(size, STEEL)
    metal_end(cv, chart.vband(0.0, band[0]), rings=2)
    metal_end(cv, chart.vband(band[1], 1.0), rings=3)
    lab = chart.vband(*band)
    cv.fill(lab, blue, bleed=2)
    cv.hband(lab, 0.7, 0.86, yellow)
    cv.text(lab, "HOMESTEAD", red, (0.3, 0.71, 0.7, 0.85), bold=0.04)
    cv.text(lab, "POTTED", WHITE, (0.32, 0.45, 0.68, 0.65), bold=0.05)
    cv.text(lab, "MEAT", WHITE, (0.36, 0.22, 0.64, 0.42), bold=0.05)
    cv.ellipse(lab, 0.1, 0.45, 0.06, 0.2, yellow)
    cv.rect(lab, 0.78, 0.1, 0.95, 0.6, WHITE)
    cv.lines_of_text(lab, 7, (90, 90, 90), 0.8, 0.93, 0.15, 0.58, rng)
    return add_grain(cv.array(), rng, 0.01)


def mustard_bottle(body: UVRect, band: tuple[float, float], cap: UVRect, nozzle: UVRect, size: int,
                   name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    yellow, red, blue = (250, 196, 0), (200, 20, 30), (30, 60, 150)
    cv = Canvas(size, yellow)
    cv.fill(body, yellow, bleed=3)
    lab = body.vband(*band)
    cv.rect(lab, 0.33, 0.1, 0.67, 0.9, WHITE)
    cv.rect(lab, 0.34, 0.12, 0.66, 0.88, yellow)
    cv.rect(lab, 0.36, 0.7, 0.64, 0.86, red)
    cv.text(lab, "GOLDEN", WHITE, (0.37, 0.71, 0.63, 0.85), bold=0.05)
    cv.text(lab, "MUSTARD", red, (0.35, 0.45, 0.65, 0.62), bold=0.06)
    cv.text(lab, "CLASSIC YELLOW", blue, (0.37, 0.32, 0.63, 0.4), bold=0.02)
    cv.polygon(lab, [(0.42, 0.15), (0.58, 0.15), (0.5, 0.28)], red)  # a pennant
    cv.rect(lab, 0.84, 0.2, 0.98, 0.7, WHITE)  # back label with fine print
    cv.lines_of_text(lab, 8, (90, 90, 90), 0.85, 0.97, 0.25, 0.68, rng)
    cv.fill(cap, red, bleed=3)
    cv.hband(cap, 0.0, 0.1, shift_color(red, 0, 1, 0.75))
    cv.fill(nozzle, red, bleed=3)
    return add_grain(cv.array(), rng, 0.012)


def bleach_cleanser(body: UVRect, band: tuple[float, float], cap: UVRect, size: int, name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    teal, green, navy = (0, 140, 170), (60, 170, 60), (20, 40, 110)
    cv = Canvas(size, WHITE)
    cv.fill(body, WHITE, bleed=3)
    lab = body.vband(*band)
    cv.rect(lab, 0.3, 0.1, 0.7, 0.95, teal)
    cv.text(lab, "SCRUBBO", WHITE, (0.32, 0.78, 0.68, 0.92), bold=0.05)
    cv.text(lab, "CLEANSER", WHITE, (0.31, 0.55, 0.69, 0.7), bold=0.05)
    cv.rect(lab, 0.36, 0.36, 0.64, 0.5, green)
    cv.text(lab, "with BLEACH", WHITE, (0.37, 0.38, 0.63, 0.48), bold=0.03)
    cv.ellipse(lab, 0.5, 0.2, 0.08, 0.07, WHITE)
    cv.text(lab, "LEMON", navy, (0.44, 0.16, 0.56, 0.24), bold=0.02)
    cv.rect(lab, 0.82, 0.15, 0.98, 0.8, (235, 240, 245))
    cv.lines_of_text(lab, 12, (60, 70, 100), 0.83, 0.97, 0.2, 0.78, rng)
    cv.text(lab, "CAUTION", (200, 30, 30), (0.05, 0.6, 0.2, 0.7), bold=0.03)
    cv.fill(cap, teal, bleed=3)
    cv.hband(cap, 0.7, 1.0, shift_color(teal, 0, 1, 0.8))
    return add_grain(cv.array(), rng, 0.01)


def large_marker(chart: UVRect, barrel: tuple[float, float], cap: tuple[float, float], size: int,
                 name: str) -> np.ndarray:
    rng = rng_for(name, "texture")
    grey = (200, 200, 196)
    cv = Canvas(size, BLACK)
    cv.fill(chart, BLACK, bleed=3)
    lab = chart.vband(*barrel)
    cv.rect(lab, 0.0, 0.1, 1.0, 0.85, grey)
    cv.text(lab, "DRYWIPE", BLACK, (0.3, 0.5, 0.7, 0.82), rotate=90, bold=0.05)
    cv.text(lab, "MARKER", (30, 60, 160), (0.3, 0.14, 0.7, 0.48), rotate=90, bold=0.05)
    cv.rect(lab, 0.8, 0.2, 0.95, 0.7, BLACK)
    capr = chart.vband(*cap)
    cv.hband(capr, 0.05, 0.12, (120, 120, 120))
    return add_grain(cv.array(), rng, 0.012)


def banana(chart: UVRect, size: int, name: str) -> np.ndarray:
    """Tube chart: u around the section, v from the blossom end (0) to the stem (1)."""
    rng = rng_for(name, "texture")
    h = w = size
    u = (np.arange(w) + 0.5) / w
    v = 1.0 - (np.arange(h) + 0.5) / h
    U, Vv = np.meshgrid(u, v)
    yellow = np.array([242, 205, 40], np.float32)
    green = np.array([150, 170, 40], np.float32)
    brown = np.array([90, 60, 20], np.float32)
    t_green = np.clip((Vv - 0.8) / 0.15, 0, 1)[..., None]
    img = yellow * (1 - t_green) + green * t_green
    ridge = np.abs(np.cos(U * 5 * np.pi))  # five ridges along the fruit
    img *= (1.0 - 0.08 * (ridge[..., None] > 0.97))
    tip = np.clip((0.05 - Vv) / 0.04, 0, 1)[..., None] + np.clip((Vv - 0.97) / 0.03, 0, 1)[..., None]
    img = img * (1 - np.clip(tip, 0, 1)) + brown * np.clip(tip, 0, 1)
    spots = smooth_noise(rng, size, 40)
    img *= (1.0 - 0.35 * np.clip(spots - 1.6, 0, 1))[..., None]
    img *= (1.0 + 0.04 * smooth_noise(rng, size, 8))[..., None]
    cv = Canvas(size, (242, 205, 40))
    cv.image.paste(Image.fromarray(np.clip(img, 0, 255).astype(np.uint8)))
    cv.ellipse(chart, 0.5, 0.55, 0.09, 0.035, (30, 90, 180), outline=WHITE, width=2)  # a sticker on one side
    cv.text(chart, "BANANA", WHITE, (0.43, 0.535, 0.57, 0.565), bold=0.02)
    return cv.array()


# ---------------------------------------------------------------------------------------------
# Open vessels and tools
# ---------------------------------------------------------------------------------------------


def plain_with_shading(color: Color, size: int, name: str, amount: float = 0.03, vertical_only: bool = False) -> np.ndarray:
    """A plain coloured plastic or ceramic. ``vertical_only`` keeps it invariant in u (axially symmetric)."""
    rng = rng_for(name, "texture")
    tex = np.tile(np.array(color, np.float32), (size, size, 1))
    if vertical_only:
        variation = np.repeat(smooth_noise(rng, size, 6)[:, :1], size, axis=1)  # varies with v only
    else:
        variation = smooth_noise(rng, size, 16)
    tex *= (1.0 + amount * variation)[..., None]
    return np.clip(tex, 0, 255).astype(np.uint8)


def mug(size: int, name: str) -> np.ndarray:
    """The YCB mug is plain glazed red, inside and out; its handle makes it asymmetric."""
    return plain_with_shading((178, 30, 36), size, name, 0.02)


def power_drill(regions: dict[str, UVRect], size: int, name: str, redesigned: bool) -> np.ndarray:
    """Drill atlas: ``housing`` (revolve chart along the motor axis), ``chuck``, ``grip`` (tube chart),
    ``battery`` (box layout inside the region, faces ``battery:+x`` …) and ``trigger``."""
    rng = rng_for(name, "texture-new" if redesigned else "texture")
    if not redesigned:
        main, second, accent, text_c = (250, 190, 10), (30, 30, 32), (250, 190, 10), BLACK
        brand, volts = "VOLTA", "18V"
    else:
        main, second, accent, text_c = (0, 128, 140), (120, 124, 130), (220, 40, 30), WHITE
        brand, volts = "VOLTA", "20V MAX"
    cv = Canvas(size, second)
    housing = regions["housing"]
    cv.fill(housing, main, bleed=3)
    if not redesigned:
        cv.hband(housing, 0.0, 0.25, second)  # black nose behind the chuck
        cv.hband(housing, 0.9, 1.0, second)
        # The chart's u = 0.25 faces −x and u = 0.75 faces +x; v runs from the rear to the chuck.
        # Rotations keep the letters upright (+z) on both sides, reading along the body.
        cv.text(housing, brand, text_c, (0.14, 0.35, 0.36, 0.85), rotate=90, bold=0.05)
        cv.text(housing, brand, text_c, (0.64, 0.35, 0.86, 0.85), rotate=270, bold=0.05)
    else:
        cv.hband(housing, 0.0, 0.4, second)
        cv.hband(housing, 0.55, 0.6, accent)
        cv.text(housing, brand, text_c, (0.66, 0.62, 0.84, 0.95), rotate=270, bold=0.05)
        cv.text(housing, "BRUSHLESS", accent, (0.16, 0.62, 0.34, 0.95), rotate=90, bold=0.03)
    cv.fill(regions["chuck"], (40, 40, 42) if not redesigned else (150, 150, 155), bleed=3)
    cv.hband(regions["chuck"], 0.3, 0.36, (90, 90, 90))
    grip = regions["grip"]
    cv.fill(grip, second, bleed=3)
    if not redesigned:
        cv.rect(grip, 0.0, 0.1, 0.2, 0.9, main)
        cv.rect(grip, 0.55, 0.1, 0.75, 0.9, main)
    else:
        cv.rect(grip, 0.4, 0.2, 0.6, 0.95, accent)
    cv.fill(regions["trigger"], second if not redesigned else accent, bleed=3)
    for face, rect in regions.items():
        if not face.startswith("battery:"):
            continue
        cv.fill(rect, second if not redesigned else main, bleed=2)
        if face == "battery:-x" or face == "battery:+x":
            if not redesigned:
                cv.rect(rect, 0.15, 0.25, 0.85, 0.75, main)
                cv.text(rect, volts, BLACK, (0.2, 0.3, 0.8, 0.7), bold=0.06)
            else:
                cv.rect(rect, 0.0, 0.7, 1.0, 0.9, second)
                cv.text(rect, volts, WHITE, (0.1, 0.15, 0.9, 0.6), bold=0.05)
    return add_grain(cv.array(), rng, 0.012)


def scissors(blade_polys: list, handle_polys: list, bounds: Sequence[float], size: int, name: str) -> np.ndarray:
    """Top-view texture for a planar-projected flat tool: blades steel, handles coloured plastic."""
    rng = rng_for(name, "texture")
    cv = Canvas(size, BLACK)
    xmin, ymin, xmax, ymax = bounds
    handle_c, blade_c = (30, 60, 140), (190, 192, 196)

    def paint(polys, color, grow_px=3):
        for poly in polys:
            for part in getattr(poly, "geoms", [poly]):
                ext = [((x - xmin) / (xmax - xmin), (y - ymin) / (ymax - ymin)) for x, y in part.exterior.coords]
                cv.draw.polygon(cv._pts(UNIT_RECT, ext), fill=color, outline=color, width=grow_px)

    paint(handle_polys, handle_c, 6)
    paint(blade_polys, blade_c)
    tex = cv.array().astype(np.float32)
    # Brushed steel: streaks along the blade (y, the image's vertical axis).
    streak = rng.standard_normal((1, size)).astype(np.float32) * 0.05
    steel = (np.abs(tex - np.array(blade_c, np.float32)).sum(-1) < 8)[..., None]
    tex = np.where(steel, tex * (1 + streak[..., None]), tex)
    return np.clip(tex, 0, 255).astype(np.uint8)
