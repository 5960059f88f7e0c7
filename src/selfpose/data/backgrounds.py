"""Procedural textures for domain randomization: tables, walls, distractors.

All functions take an explicit ``numpy.random.Generator`` and return (S, S, 3)
uint8 sRGB images; nothing here is read from disk.
"""

from __future__ import annotations

import cv2
import numpy as np


def _value_noise(rng: np.random.Generator, size: int, octaves: int = 4) -> np.ndarray:
    """Fractal value noise in [0, 1], (size, size)."""
    out = np.zeros((size, size), np.float32)
    amp, total = 1.0, 0.0
    for o in range(octaves):
        cells = 2 ** (o + 2)
        grid = rng.random((cells + 1, cells + 1)).astype(np.float32)
        out += amp * cv2.resize(grid, (size, size), interpolation=cv2.INTER_CUBIC)
        total += amp
        amp *= 0.5
    out /= total
    return np.clip((out - out.min()) / max(float(out.max() - out.min()), 1e-6), 0, 1)


def _palette(rng: np.random.Generator, n: int) -> np.ndarray:
    """n random colours (n, 3) float in [0, 255], biased to the muted tones of rooms and tables."""
    hsv = np.stack([rng.uniform(0, 180, n), rng.uniform(0, 200, n), rng.uniform(40, 250, n)], axis=1)
    return cv2.cvtColor(hsv.astype(np.uint8)[None], cv2.COLOR_HSV2RGB)[0].astype(np.float32)


def random_texture(rng: np.random.Generator, size: int = 256) -> np.ndarray:
    """One texture of a random kind: noise, wood grain, tiles/checker, stripes, speckle or a plain colour."""
    kind = rng.choice(["noise", "wood", "tiles", "stripes", "speckle", "plain"], p=[0.25, 0.2, 0.15, 0.15, 0.15, 0.1])
    c = _palette(rng, 3)
    yy, xx = np.mgrid[0:size, 0:size].astype(np.float32) / size
    if kind == "noise":
        t = _value_noise(rng, size)[..., None]
        img = c[0] * (1 - t) + c[1] * t
    elif kind == "wood":
        warp = _value_noise(rng, size, 3)
        angle = rng.uniform(0, np.pi)
        s = np.cos(angle) * xx + np.sin(angle) * yy
        t = 0.5 + 0.5 * np.sin(2 * np.pi * (rng.uniform(6, 20) * s + 3 * warp))
        img = c[0] * (1 - 0.35 * t[..., None]) + 0.1 * c[1] * t[..., None]
    elif kind == "tiles":
        n = int(rng.integers(2, 12))
        t = ((np.floor(xx * n) + np.floor(yy * n)) % 2)[..., None]
        img = c[0] * (1 - t) + c[1] * t
        line = ((xx * n) % 1 < 0.04) | ((yy * n) % 1 < 0.04)
        img[line] = c[2]
    elif kind == "stripes":
        n = rng.uniform(3, 25)
        angle = rng.uniform(0, np.pi)
        s = np.cos(angle) * xx + np.sin(angle) * yy
        t = ((s * n) % 1 < rng.uniform(0.2, 0.8))[..., None].astype(np.float32)
        img = c[0] * (1 - t) + c[1] * t
    elif kind == "speckle":
        img = np.broadcast_to(c[0], (size, size, 3)).copy()
        dots = rng.random((size, size)) < rng.uniform(0.01, 0.1)
        img[dots] = c[1]
        img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.5, 1.5))
    else:
        img = np.broadcast_to(c[0], (size, size, 3)).copy()
    img = img + rng.normal(0, rng.uniform(0, 8), img.shape)
    return np.clip(img, 0, 255).astype(np.uint8)
