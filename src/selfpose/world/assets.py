"""Files PyBullet needs for an object: a textured visual mesh and a collision shape, cached by content.

For every :class:`~selfpose.objects.model.ObjectModel` the world writes, under
``<cache>/world_assets/<content hash>-v<ASSET_VERSION>/``:

- ``visual.obj`` + ``texture.png``: the mesh with its UVs and the *physical*
  texture (what the world shows, not the catalog's). A vertex-coloured model is
  baked into a palette texture with one texel per face, so PyBullet's
  TinyRenderer, which only knows textures, shows it with flat face colours.
- ``collision.obj``: the collision geometry. Convex objects (mesh volume at
  least ``CONVEX_RATIO`` of its hull's) get their convex hull; concave ones
  (mugs, bowls, tools) a convex decomposition by ``pybullet.vhacd``, which PyBullet
  loads as a compound of convex parts. ``meta.json`` records which.
- ``meta.json``: centre of mass (object frame, metres), collision kind, material facts.

Entries are written in a temporary directory and renamed into place, so an
interrupted build leaves nothing half-written, and a changed model gets a new key.
"""

from __future__ import annotations

import contextlib
import json
import os
import sys
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from selfpose.cache import atomic_directory, resolve_cache_dir
from selfpose.objects.model import Material, ObjectModel

#: Bump whenever what is built changes (formats, CONVEX_RATIO, HULL_DIRECTIONS, V-HACD settings, textures).
ASSET_VERSION = 2
#: A watertight mesh with at least this fraction of its convex hull's volume collides as its hull
#: (cans with rims are about 0.9; mugs, bowls, tools far below).
CONVEX_RATIO = 0.85
#: Collision hulls keep at most this many support points: PyBullet's polyhedral contacts slow
#: down sharply with hull size, and 128 directions keep the shape within about a millimetre.
HULL_DIRECTIONS = 128
#: V-HACD voxel resolution (its default); about 1–3 s per object on one core.
VHACD_RESOLUTION = 100_000


@dataclass(frozen=True)
class ObjectAssets:
    """Paths and facts of one object's PyBullet assets.

    Attributes:
        visual_obj, texture_png, collision_obj: files to hand to PyBullet.
        collision_kind: ``"convex_hull"`` or ``"vhacd"``.
        center_of_mass: (3,) metres, object frame.
        metallic, specular, shininess: the physical material's surface facts.
    """

    directory: Path
    visual_obj: Path
    texture_png: Path
    collision_obj: Path
    collision_kind: str
    center_of_mass: np.ndarray
    metallic: bool
    specular: float
    shininess: float


# -- OBJ / PNG writing ---------------------------------------------------------------------

def write_obj(path: Path, vertices: np.ndarray, faces: np.ndarray, uv: np.ndarray | None = None,
              normals: np.ndarray | None = None) -> None:
    """Write a triangle mesh as Wavefront OBJ: vertices (V, 3) metres, faces (F, 3), optional uv (V, 2), normals (V, 3)."""
    lines = ["# selfpose world asset"]
    lines += [f"v {x:.7f} {y:.7f} {z:.7f}" for x, y, z in np.asarray(vertices, dtype=np.float64)]
    if uv is not None:
        lines += [f"vt {s:.7f} {t:.7f}" for s, t in np.asarray(uv, dtype=np.float64)]
    if normals is not None:
        lines += [f"vn {x:.6f} {y:.6f} {z:.6f}" for x, y, z in np.asarray(normals, dtype=np.float64)]
    f1 = np.asarray(faces, dtype=np.int64) + 1
    if uv is not None and normals is not None:
        lines += [f"f {a}/{a}/{a} {b}/{b}/{b} {c}/{c}/{c}" for a, b, c in f1]
    elif uv is not None:
        lines += [f"f {a}/{a} {b}/{b} {c}/{c}" for a, b, c in f1]
    elif normals is not None:
        lines += [f"f {a}//{a} {b}//{b} {c}//{c}" for a, b, c in f1]
    else:
        lines += [f"f {a} {b} {c}" for a, b, c in f1]
    Path(path).write_text("\n".join(lines) + "\n")


def write_png(path: Path, image: np.ndarray) -> None:
    """Write an (H, W, 3) uint8 image as PNG."""
    from PIL import Image

    Image.fromarray(np.ascontiguousarray(image, dtype=np.uint8)).save(path)


def bake_vertex_colors(vertices: np.ndarray, faces: np.ndarray, normals: np.ndarray, colors: np.ndarray):
    """Turn a vertex-coloured mesh into a textured one with a flat colour per face.

    Returns (vertices (3F, 3), faces (F, 3), normals (3F, 3), uv (3F, 2), texture (S, S, 3) uint8):
    each face gets three own vertices whose UVs all point at the centre of its palette texel.
    """
    face_rgb = colors[faces].astype(np.float64).mean(axis=1).round().astype(np.uint8)
    palette, index = np.unique(face_rgb, axis=0, return_inverse=True)
    index = index.reshape(-1)
    side = max(2, int(np.ceil(np.sqrt(len(palette)))))
    texture = np.zeros((side * side, 3), np.uint8)
    texture[: len(palette)] = palette
    texture = texture.reshape(side, side, 3)
    row, col = np.divmod(index, side)
    # texture row 0 is the top of the image, which is v = 1
    face_uv = np.stack([(col + 0.5) / side, 1.0 - (row + 0.5) / side], axis=1)
    new_faces = np.arange(3 * len(faces)).reshape(-1, 3)
    return (vertices[faces].reshape(-1, 3), new_faces, normals[faces].reshape(-1, 3),
            np.repeat(face_uv, 3, axis=0), texture)


@contextlib.contextmanager
def _quiet_stdout():
    """Silence C-level stdout (V-HACD prints its progress there)."""
    sys.stdout.flush()
    saved = os.dup(1)
    devnull = os.open(os.devnull, os.O_WRONLY)
    try:
        os.dup2(devnull, 1)
        yield
    finally:
        os.dup2(saved, 1)
        os.close(saved)
        os.close(devnull)


# -- the asset store -----------------------------------------------------------------------

def _material_texture(model: ObjectModel, material: Material):
    """(vertices, faces, normals, uv, texture) ready for a textured OBJ."""
    if material.texture is not None:
        return model.vertices, model.faces, model.normals, model.uv, material.texture
    return bake_vertex_colors(model.vertices, model.faces, model.normals, material.vertex_colors)


def collision_geometry(model: ObjectModel) -> tuple[str, object, np.ndarray]:
    """Decide how ``model`` collides: (kind, merged trimesh, centre of mass (3,) metres)."""
    import trimesh

    mesh = trimesh.Trimesh(model.vertices.astype(np.float64), model.faces, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    hull = mesh.convex_hull
    watertight = bool(mesh.is_watertight and mesh.is_winding_consistent)
    if watertight and mesh.volume > 0:
        ratio = float(mesh.volume / hull.volume)
        com = np.asarray(mesh.center_mass, dtype=np.float64)
    else:
        ratio = 0.0  # volume unknown: let the decomposition decide
        com = np.asarray(hull.center_mass, dtype=np.float64)
    kind = "convex_hull" if ratio >= CONVEX_RATIO else "vhacd"
    return kind, mesh, com


def fibonacci_sphere(n: int) -> np.ndarray:
    """``n`` nearly uniform unit directions (n, 3)."""
    k = np.arange(n) + 0.5
    z = 1 - 2 * k / n
    r = np.sqrt(1 - z**2)
    phi = np.pi * (1 + 5**0.5) * k
    return np.stack([r * np.cos(phi), r * np.sin(phi), z], axis=1)


def simplified_hull(vertices: np.ndarray, directions: int = HULL_DIRECTIONS):
    """Convex hull (a trimesh) of the support points of ``vertices`` (N, 3) in ``directions`` directions.

    Every kept vertex is an extreme point of the original hull, so the result lies
    inside it and touches it in all sampled directions.
    """
    import trimesh

    v = np.asarray(vertices, dtype=np.float64)
    hull = trimesh.Trimesh(v, process=False).convex_hull
    if len(hull.vertices) <= directions:
        return hull
    d = np.vstack([fibonacci_sphere(directions), np.eye(3), -np.eye(3)])
    idx = np.unique(np.argmax(hull.vertices @ d.T, axis=0))
    return trimesh.Trimesh(hull.vertices[idx], process=False).convex_hull


class WorldAssets:
    """Builds and caches the PyBullet files of objects and of the cell (table, floor)."""

    def __init__(self, cache_dir: str | os.PathLike | None = None):
        self.root = resolve_cache_dir(cache_dir) / "world_assets"

    def object_assets(self, model: ObjectModel) -> ObjectAssets:
        entry = self.root / f"{model.content_hash[:24]}-v{ASSET_VERSION}"
        if not (entry / "meta.json").is_file():
            self._build_object(model, entry)
        return self._read(entry)

    def _read(self, entry: Path) -> ObjectAssets:
        meta = json.loads((entry / "meta.json").read_text())
        return ObjectAssets(
            directory=entry,
            visual_obj=entry / "visual.obj",
            texture_png=entry / "texture.png",
            collision_obj=entry / "collision.obj",
            collision_kind=meta["collision_kind"],
            center_of_mass=np.array(meta["center_of_mass"], dtype=np.float64),
            metallic=bool(meta["metallic"]),
            specular=float(meta["specular"]),
            shininess=float(meta["shininess"]),
        )

    def _build_object(self, model: ObjectModel, entry: Path) -> None:
        import pybullet

        mat = model.physical
        verts, faces, normals, uv, texture = _material_texture(model, mat)
        kind, mesh, com = collision_geometry(model)
        with atomic_directory(entry) as tmp:
            write_obj(tmp / "visual.obj", verts, faces, uv=uv, normals=normals)
            write_png(tmp / "texture.png", texture)
            if kind == "convex_hull":
                hull = simplified_hull(mesh.vertices)
                write_obj(tmp / "collision.obj", hull.vertices, hull.faces)
            else:
                write_obj(tmp / "source.obj", mesh.vertices, mesh.faces)
                with tempfile.TemporaryDirectory() as logdir, _quiet_stdout():
                    pybullet.vhacd(str(tmp / "source.obj"), str(tmp / "collision.obj"),
                                   str(Path(logdir) / "vhacd.log"), resolution=VHACD_RESOLUTION,
                                   concavity=0.0025)
                (tmp / "source.obj").unlink()
                if not (tmp / "collision.obj").is_file() or (tmp / "collision.obj").stat().st_size == 0:
                    hull = simplified_hull(mesh.vertices)  # decomposition failed: the hull still collides sensibly
                    write_obj(tmp / "collision.obj", hull.vertices, hull.faces)
                    kind = "convex_hull"
            meta = {
                "name": model.name,
                "content_hash": model.content_hash,
                "asset_version": ASSET_VERSION,
                "collision_kind": kind,
                "center_of_mass": [float(c) for c in com],
                "metallic": bool(mat.metallic),
                "specular": float(mat.specular),
                "shininess": float(mat.shininess),
            }
            (tmp / "meta.json").write_text(json.dumps(meta, indent=2))

    # -- the cell -------------------------------------------------------------------------
    def slab(self, name: str, size: tuple[float, float, float], texture, key: str,
             sides: bool = True) -> tuple[Path, Path]:
        """A box's visible faces (size in metres, centred at the origin), the top carrying ``texture``; returns (obj, png).

        ``texture`` is a function returning the (H, W, 3) uint8 image, called only
        when the entry is built. The bottom face is left out (never seen from
        above), and with ``sides=False`` the sides too: TinyRenderer pays for every
        triangle's screen bounding box, seen or not, so hidden faces cost frame time.
        """
        entry = self.root / f"cell-{name}-{key}{'' if sides else '-top'}-v{ASSET_VERSION}"
        if not (entry / "visual.obj").is_file():
            with atomic_directory(entry) as tmp:
                verts, faces, uv, normals = _box_with_top_uv(np.asarray(size, dtype=np.float64), sides)
                write_obj(tmp / "visual.obj", verts, faces, uv=uv, normals=normals)
                write_png(tmp / "texture.png", texture())
        return entry / "visual.obj", entry / "texture.png"


def _box_with_top_uv(size: np.ndarray, sides: bool = True):
    """The top (and side) faces of a box, own vertices per face; the top spans the whole texture, the sides a strip."""
    h = size / 2.0
    faces_def = [  # (normal, u axis, v axis)
        ((0, 0, 1), (1, 0, 0), (0, 1, 0)),
        ((1, 0, 0), (0, 1, 0), (0, 0, 1)),
        ((-1, 0, 0), (0, -1, 0), (0, 0, 1)),
        ((0, 1, 0), (-1, 0, 0), (0, 0, 1)),
        ((0, -1, 0), (1, 0, 0), (0, 0, 1)),
    ]
    if not sides:
        faces_def = faces_def[:1]
    verts, uvs, norms, faces = [], [], [], []
    for k, (n, a, b) in enumerate(faces_def):
        n, a, b = (np.array(x, dtype=np.float64) for x in (n, a, b))
        centre = n * h
        ea, eb = a * h, b * h
        corners = [centre - ea - eb, centre + ea - eb, centre + ea + eb, centre - ea + eb]
        if k == 0:
            corner_uv = [(0, 0), (1, 0), (1, 1), (0, 1)]
        else:  # sides and bottom reuse a thin strip of the texture's edge
            corner_uv = [(0, 0), (1, 0), (1, 0.02), (0, 0.02)]
        base = len(verts)
        verts += corners
        uvs += corner_uv
        norms += [n] * 4
        faces += [(base, base + 1, base + 2), (base, base + 2, base + 3)]
    return np.array(verts), np.array(faces), np.array(uvs, dtype=np.float64), np.array(norms)


# -- procedural textures of the cell -----------------------------------------------------

def _value_noise(rng: np.random.Generator, shape: tuple[int, int], cells: tuple[int, int]) -> np.ndarray:
    """Smooth noise in [0, 1] of ``shape``, bilinearly interpolated from a ``cells`` grid."""
    import cv2

    grid = rng.random((cells[0] + 1, cells[1] + 1)).astype(np.float32)
    return cv2.resize(grid, (shape[1], shape[0]), interpolation=cv2.INTER_CUBIC).clip(0, 1)


def wood_texture(seed: int = 0, size: int = 1024) -> np.ndarray:
    """A light wood table top, (size, size, 3) uint8: grain along the texture's u axis."""
    rng = np.random.default_rng(seed)
    v = np.linspace(0, 1, size)[:, None]
    u = np.linspace(0, 1, size)[None, :]
    warp = _value_noise(rng, (size, size), (5, 2)) * 2.5
    grain = 0.5 + 0.5 * np.sin(2 * np.pi * (v * 90 + warp + 0.15 * np.sin(u * 5)))
    fine = _value_noise(rng, (size, size), (300, 20))
    planks = (np.floor(v * 8) % 2) * 0.08
    t = 0.22 * grain + 0.35 * fine + planks + 0.1
    light = np.array([200, 164, 122], np.float64)
    dark = np.array([150, 108, 72], np.float64)
    img = light * (1 - t[..., None]) + dark * t[..., None]
    return img.clip(0, 255).astype(np.uint8)


def floor_texture(seed: int = 0, size: int = 512) -> np.ndarray:
    """A grey speckled floor, (size, size, 3) uint8."""
    rng = np.random.default_rng(seed + 1)
    n = 0.6 * _value_noise(rng, (size, size), (40, 40)) + 0.4 * rng.random((size, size))
    img = 95 + 40 * n
    return np.repeat(img[..., None], 3, axis=2).clip(0, 255).astype(np.uint8)
