"""Small meshes made by the tests themselves (no data files in the repository)."""

from __future__ import annotations

import numpy as np


def textured_box(size=(0.1, 0.06, 0.04)):
    """A box with 4 vertices per face (so each face has its own UV square).

    Returns vertices (24, 3) metres, faces (12, 3), uv (24, 2), outward CCW winding.
    """
    half = np.asarray(size, dtype=np.float64) / 2
    verts, faces, uvs = [], [], []
    for axis in range(3):
        for sign in (-1.0, 1.0):
            n = np.zeros(3)
            n[axis] = sign
            a = np.zeros(3)
            a[(axis + 1) % 3] = 1.0
            b = np.cross(n, a)
            base = len(verts)
            for s, t in ((-1, -1), (1, -1), (1, 1), (-1, 1)):
                verts.append((n + s * a + t * b) * half)
                uvs.append(((s + 1) / 2, (t + 1) / 2))
            faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(verts), np.array(faces), np.array(uvs)


def checker_texture(n=64, cells=4, colours=((220, 40, 40), (40, 40, 220))):
    """An (n, n, 3) uint8 checkerboard."""
    i, j = np.meshgrid(np.arange(n) * cells // n, np.arange(n) * cells // n, indexing="ij")
    tex = np.empty((n, n, 3), np.uint8)
    tex[(i + j) % 2 == 0] = colours[0]
    tex[(i + j) % 2 == 1] = colours[1]
    return tex
