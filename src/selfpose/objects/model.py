"""The object model: geometry, what the system knows of its look, and what the world shows.

An :class:`ObjectModel` is the unit every later part works with: the renderer
draws it, the world spawns it, the networks learn it, PoseRBPF tracks it. It is
immutable and carries a content hash, so every derived asset (SDF, grasps,
codebook) can be cached under a key that changes exactly when the model does.

Frames and units: vertices are in the object frame in metres. For the built-in
proxies the origin is the centre of the bounding box and z is the object's up
axis when it stands on a table. Imported models keep their own origin, as BOP
models do.
"""

from __future__ import annotations

import hashlib
import json
from dataclasses import dataclass, field, replace
from enum import Enum
from functools import cached_property

import numpy as np


class Symmetry(str, Enum):
    """Symmetry class of an object's shape and appearance, which decides ADD versus ADD-S.

    ``NONE``: no symmetry; scored with ADD. ``AXIAL``: continuous rotation about
    the model's z axis leaves it unchanged (a plain bowl). ``DISCRETE``: a finite
    set of rotations does (a plain box). The last two are scored with ADD-S.
    """

    NONE = "none"
    AXIAL = "axial"
    DISCRETE = "discrete"

    @property
    def uses_add_s(self) -> bool:
        return self is not Symmetry.NONE


@dataclass(frozen=True, eq=False)
class Material:
    """How a surface looks under Phong shading.

    Exactly one of ``texture`` (H, W, 3) uint8 sRGB, sampled with the model's
    UVs, or ``vertex_colors`` (V, 3) uint8 is set. ``specular`` is the strength
    of the highlight in [0, 1]; ``shininess`` its Phong exponent. ``metallic``
    marks surfaces whose reflections a sensor struggles with (the world uses it
    for highlights and depth holes).
    """

    texture: np.ndarray | None = None
    vertex_colors: np.ndarray | None = None
    specular: float = 0.15
    shininess: float = 16.0
    metallic: bool = False

    def __post_init__(self) -> None:
        if (self.texture is None) == (self.vertex_colors is None):
            raise ValueError("Material needs exactly one of texture or vertex_colors")
        if self.texture is not None:
            tex = np.ascontiguousarray(self.texture, dtype=np.uint8)
            if tex.ndim != 3 or tex.shape[2] != 3:
                raise ValueError(f"texture must be (H, W, 3) uint8, got shape {tex.shape}")
            object.__setattr__(self, "texture", tex)
        if self.vertex_colors is not None:
            vc = np.ascontiguousarray(self.vertex_colors, dtype=np.uint8)
            if vc.ndim != 2 or vc.shape[1] != 3:
                raise ValueError(f"vertex_colors must be (V, 3) uint8, got shape {vc.shape}")
            object.__setattr__(self, "vertex_colors", vc)

    def digest(self, h: hashlib._Hash) -> None:
        """Feed everything that defines this material into a hash."""
        for name in ("texture", "vertex_colors"):
            arr = getattr(self, name)
            h.update(name.encode())
            if arr is not None:
                h.update(repr(arr.shape).encode())
                h.update(arr.tobytes())
        h.update(json.dumps([round(self.specular, 6), round(self.shininess, 6), self.metallic]).encode())


@dataclass(frozen=True, eq=False)
class ObjectModel:
    """A rigid object: a triangle mesh, its catalog look, its physical look, and its physical facts.

    Attributes:
        name: catalog name, e.g. ``"005_tomato_soup_can"``'s short form ``"tomato_soup_can"``.
        vertices: (V, 3) float32, metres, object frame.
        faces: (F, 3) int32 indices into ``vertices``, counter-clockwise seen from outside.
        normals: (V, 3) float32 unit vertex normals.
        uv: (V, 2) float32 texture coordinates in [0, 1] (v up), or None for a vertex-coloured model.
        catalog: what the system knows of the object's look (its model texture).
        physical: what the simulated world shows; differs from ``catalog`` where the
            real object differs from its model (textureless, metallic, product update).
        symmetry: symmetry class, deciding ADD or ADD-S.
        mass: kilograms.
        size: (3,) extents along the model axes, metres, as declared by the source
            (the YCB published size for the built-in proxies).
        source: where the model came from, e.g. ``"procedural:ycb-002"`` or ``"import:/path/mug.obj"``.
        notes: free-form remarks (e.g. "not watertight: SDF sign is approximate").
    """

    name: str
    vertices: np.ndarray
    faces: np.ndarray
    normals: np.ndarray
    uv: np.ndarray | None
    catalog: Material
    physical: Material
    symmetry: Symmetry = Symmetry.NONE
    mass: float = 0.1
    size: np.ndarray = field(default_factory=lambda: np.zeros(3))
    source: str = ""
    notes: tuple[str, ...] = ()

    def __post_init__(self) -> None:
        v = np.ascontiguousarray(self.vertices, dtype=np.float32)
        f = np.ascontiguousarray(self.faces, dtype=np.int32)
        n = np.ascontiguousarray(self.normals, dtype=np.float32)
        if v.ndim != 2 or v.shape[1] != 3 or len(v) == 0:
            raise ValueError(f"{self.name}: vertices must be (V, 3) with V > 0, got {v.shape}")
        if f.ndim != 2 or f.shape[1] != 3 or len(f) == 0:
            raise ValueError(f"{self.name}: the mesh has no faces")
        if f.min() < 0 or f.max() >= len(v):
            raise ValueError(f"{self.name}: face indices out of range")
        if n.shape != v.shape:
            raise ValueError(f"{self.name}: normals must match vertices, got {n.shape} vs {v.shape}")
        object.__setattr__(self, "vertices", v)
        object.__setattr__(self, "faces", f)
        object.__setattr__(self, "normals", n)
        if self.uv is not None:
            uv = np.ascontiguousarray(self.uv, dtype=np.float32)
            if uv.shape != (len(v), 2):
                raise ValueError(f"{self.name}: uv must be (V, 2), got {uv.shape}")
            object.__setattr__(self, "uv", uv)
        for label, mat in (("catalog", self.catalog), ("physical", self.physical)):
            if mat.texture is not None and self.uv is None:
                raise ValueError(f"{self.name}: {label} material has a texture but the mesh has no UVs")
            if mat.vertex_colors is not None and len(mat.vertex_colors) != len(v):
                raise ValueError(f"{self.name}: {label} vertex colours do not match the vertices")
        object.__setattr__(self, "size", np.asarray(self.size, dtype=np.float64).reshape(3))
        object.__setattr__(self, "symmetry", Symmetry(self.symmetry))
        object.__setattr__(self, "notes", tuple(self.notes))

    @cached_property
    def extents(self) -> np.ndarray:
        """(3,) axis-aligned extents of the mesh in the object frame, metres."""
        return (self.vertices.max(0) - self.vertices.min(0)).astype(np.float64)

    @cached_property
    def diameter(self) -> float:
        """Largest distance between two vertices, metres (as in BOP's models_info)."""
        from scipy.spatial import ConvexHull

        pts = self.vertices.astype(np.float64)
        try:
            pts = pts[ConvexHull(pts).vertices]
        except Exception:  # degenerate (flat) hulls: fall back to all points
            pass
        if len(pts) > 4000:
            pts = pts[np.linspace(0, len(pts) - 1, 4000).astype(int)]
        d = np.sqrt(((pts[:, None, :] - pts[None, :, :]) ** 2).sum(-1))
        return float(d.max())

    @cached_property
    def content_hash(self) -> str:
        """Hex SHA-256 over everything that defines the model; stable across builds and machines."""
        h = hashlib.sha256()
        h.update(self.name.encode())
        for arr in (self.vertices, self.faces, self.normals):
            h.update(repr(arr.shape).encode())
            h.update(arr.tobytes())
        h.update(b"uv")
        if self.uv is not None:
            h.update(self.uv.tobytes())
        self.catalog.digest(h)
        self.physical.digest(h)
        h.update(json.dumps([self.symmetry.value, round(self.mass, 9), [round(float(s), 9) for s in self.size]]).encode())
        return h.hexdigest()

    @property
    def short_hash(self) -> str:
        return self.content_hash[:12]

    def hull_vertices(self) -> np.ndarray:
        """Vertices (N, 3) of the convex hull of the mesh, object frame, metres (computed on each call: cache by ``content_hash``)."""
        from scipy.spatial import ConvexHull

        v = self.vertices.astype(np.float64)
        return v[ConvexHull(v).vertices]

    def to_trimesh(self):
        """The geometry as a ``trimesh.Trimesh`` (no processing, vertex order kept)."""
        import trimesh

        return trimesh.Trimesh(self.vertices, self.faces, vertex_normals=self.normals, process=False)

    def is_watertight(self) -> bool:
        """True when every edge is shared by exactly two faces with consistent winding.

        Seams in the UV layout duplicate vertices, so positions are merged before the check.
        """
        import trimesh

        mesh = trimesh.Trimesh(self.vertices, self.faces, process=False)
        mesh.merge_vertices(merge_tex=True, merge_norm=True)
        return bool(mesh.is_watertight and mesh.is_winding_consistent)


def is_plain(material: Material) -> bool:
    """True for a look of one colour (an untextured import's plain albedo): it says nothing of the object's appearance."""
    vc = material.vertex_colors
    return material.texture is None and vc is not None and bool((vc == vc[0]).all())


def with_look(model: ObjectModel, vertex_colors: np.ndarray, note: str) -> ObjectModel:
    """``model`` with catalog look ``vertex_colors`` (V, 3) uint8 (its shininess kept; the world's look unchanged)."""
    mat = model.catalog
    look = Material(vertex_colors=vertex_colors, specular=mat.specular, shininess=mat.shininess, metallic=mat.metallic)
    return replace(model, catalog=look, notes=(*model.notes, note))
