"""Signed distance fields of object models, for SDF pose refinement (paper III-B.3).

Refinement minimises Σ|SDF(p_i; t, R)| over back-projected depth points, so it
needs the signed distance and its gradient at thousands of points per
iteration. A :class:`SignedDistanceField` is a regular grid of distances in the
object frame, sampled once per model and queried by trilinear interpolation;
:func:`cached_sdf` keeps it under ``<cache>/sdf/``, keyed by the model's content
hash and the grid settings.

Distances are exact point-to-triangle distances from libigl's AABB tree; the
sign comes from the generalized winding number (Jacobson et al. 2013): a point
is inside where the winding number of the triangle soup is ≥ ½. Unlike ray
parity or pseudonormals, this stays right on meshes with holes, seams and
duplicated vertices, which is what scanned and imported models are. Measured
by ``benchmarks/bench_sdf.py`` on this machine class (2 cores), 4 mm grid over
the mustard bottle + 2 cm (56,160 points):

================================  ========  =========  ======================  ==============
library (sign)                    8k faces  33k faces  |Δd| vs trimesh          holed-mesh signs
================================  ========  =========  ======================  ==============
trimesh 5.2.0 (ray containment)   34 s      144 s      (reference)             30 wrong
libigl 2.6.3 winding number       0.56 s    1.21 s     0.02 mm, 0 sign flips   0 wrong
libigl 2.6.3 fast winding number  0.32 s    0.61 s     0.13 mm, 2 flips at     0 wrong
                                                       the surface
libigl 2.6.3 pseudonormal         0.22 s    0.57 s     16 mm, 6 flips          198 wrong
point-cloud-utils 0.34.0 (FWN)    0.40 s    0.78 s     0.13 mm, 2 flips        0 wrong
open3d 0.20.0 ray parity (9 rays) 0.27 s    0.63 s     0.02 mm, 6 flips        417 wrong
================================  ========  =========  ======================  ==============

(Holed meshes: a box and a cylinder with a few faces deleted, and both with the
bottom missing, 2,000 inside and 2,000 outside points each. The 0.02 mm are
trimesh's: its closest point misses the nearest triangle now and then, while
libigl and open3d agree to 1e-8 m. open3d's wheel also needs the system's
libusb-1.0 to import.) Exact winding numbers cost twice the fast ones, but a
field is built once per model and cached, so the exact sign wins.
"""

from __future__ import annotations

import io
import zipfile
from dataclasses import dataclass
from pathlib import Path

import igl
import numpy as np

from selfpose.cache import atomic_write_bytes, resolve_cache_dir
from selfpose.objects.model import ObjectModel

DEFAULT_VOXEL = 0.003
"""Grid spacing, metres: a fixed metric size, because refinement's error budget is metric (depth noise is mm).

Measured on the catalog's mustard_bottle, mug, cracker_box and tomato_soup_can
(4,000 surface samples each; error = |interpolated − exact| at the surface):

=====  =================  ============  ======================
voxel  median             max           build (2 cores)
=====  =================  ============  ======================
2 mm   ≤ 0.008 mm         0.24–0.57 mm  2.6–4.0 s
3 mm   ≤ 0.032 mm         0.70–0.82 mm  0.7–1.6 s
4 mm   ≤ 0.12 mm          1.1–1.3 mm    0.4–0.7 s
=====  =================  ============  ======================

3 mm is the coarsest spacing that keeps every sample under 1 mm; the
largest errors sit at edges and in thin walls (the mug), where the distance
field has a kink inside a voxel. At 3 mm the gradient at a surface sample is
within a median 0–2° of the face normal; the thin large_marker (9 mm radius)
stays under 0.60 mm and the power_drill under 0.89 mm; the largest YCB object,
pitcher_base (17k faces, a 70 × 51 × 93 grid), builds in 5.7 s. Querying 5,000
points takes ≈ 0.5 ms with gradients, 0.3 ms without. (Times on 2 cores with
a training job running beside.)
"""

DEFAULT_MAX_POINTS = 2_000_000
"""Largest grid built by default (8 MB of float32; a 3 mm grid over a 0.38 m cube); bigger models get a coarser spacing."""

DEFAULT_PADDING = 0.02
"""Margin around the model's bounding box, metres: the paper's refinement margin m, so points kept by it fall in the grid."""

SIGN_METHOD = "igl-winding-number"
"""How the sign is decided; stored with every cached field, which is rebuilt when it differs."""


@dataclass(frozen=True, eq=False)
class SignedDistanceField:
    """Signed distances to an object's surface on a regular grid in the object frame.

    Attributes:
        origin: (3,) float64, metres: the centre of voxel ``[0, 0, 0]``; voxel
            ``[i, j, k]`` is centred at ``origin + voxel * (i, j, k)``.
        voxel: grid spacing, metres.
        values: (nx, ny, nz) float32, metres; negative inside the object. Each
            axis has at least 2 samples.
        model_hash: content hash of the model it was built from ("" if unknown).
    """

    origin: np.ndarray
    voxel: float
    values: np.ndarray
    model_hash: str = ""

    def __post_init__(self) -> None:
        origin = np.asarray(self.origin, dtype=np.float64).reshape(3)
        values = np.ascontiguousarray(self.values, dtype=np.float32)
        if values.ndim != 3 or min(values.shape) < 2:
            raise ValueError(f"values must be (nx, ny, nz) with every n >= 2, got {values.shape}")
        if not self.voxel > 0:
            raise ValueError(f"voxel must be positive, got {self.voxel}")
        object.__setattr__(self, "origin", origin)
        object.__setattr__(self, "voxel", float(self.voxel))
        object.__setattr__(self, "values", values)

    @property
    def shape(self) -> tuple[int, int, int]:
        return tuple(int(n) for n in self.values.shape)

    @property
    def upper(self) -> np.ndarray:
        """(3,) metres: the centre of the last voxel, the far corner of the grid box."""
        return self.origin + self.voxel * (np.asarray(self.shape, dtype=np.float64) - 1)

    def query(self, points: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """Signed distance and its gradient at points in the object frame.

        Inside the grid box (the box spanned by the voxel centres) the field is
        the trilinear interpolant of ``values`` and the gradient its exact
        derivative (continuous within a cell, with jumps across cell faces).
        Outside, the point is clamped to the box, the interpolant taken there,
        and the Euclidean distance from the point to the box added: the value
        keeps growing away from the grid, continuously across its boundary, and
        along the clamped axes the gradient is the outward unit vector from the
        box to the point (along the others it is the interpolant's).

        Args:
            points: (N, 3) metres, object frame.

        Returns:
            distance (N,) float64 metres, negative inside; gradient (N, 3)
            float64, metres per metre (unitless), object frame.
        """
        return self._evaluate(points, with_gradient=True)

    def distance(self, points: np.ndarray) -> np.ndarray:
        """Signed distance (N,) float64 metres at points (N, 3) metres: :meth:`query` without the gradient."""
        return self._evaluate(points, with_gradient=False)[0]

    def _evaluate(self, points: np.ndarray, with_gradient: bool) -> tuple[np.ndarray, np.ndarray | None]:
        p = np.asarray(points, dtype=np.float64).reshape(-1, 3)
        nx, ny, nz = self.values.shape
        g = (p - self.origin) / self.voxel  # continuous grid coordinates
        gc = np.minimum(np.maximum(g, 0.0), (nx - 1.0, ny - 1.0, nz - 1.0))  # clamped to the grid box
        outside = (g - gc) * self.voxel  # metres from the grid box to the point, per axis
        cell = np.minimum(gc.astype(np.int64), (nx - 2, ny - 2, nz - 2))  # gc >= 0, so astype is floor
        f = gc - cell
        base = (cell[:, 0] * ny + cell[:, 1]) * nz + cell[:, 2]
        sx, sy = ny * nz, nz
        # the cell's 8 corners (8, N), in the order c000 c001 c010 c011 c100 c101 c110 c111 (x, y, z bits)
        c = self.values.reshape(-1)[base + np.array([0, 1, sy, sy + 1, sx, sx + 1, sx + sy, sx + sy + 1])[:, None]]
        fx, fy, fz = f[:, 0], f[:, 1], f[:, 2]
        # Interpolate along z, then y, then x (the corner pairs as rows, each step one operation); keep the
        # partial differences for the gradient.
        dz = c[1::2] - c[0::2]  # dz00, dz01, dz10, dz11
        cz = c[0::2] + fz * dz  # c00, c01, c10, c11
        dy = cz[1::2] - cz[0::2]  # dy0, dy1
        cy = cz[0::2] + fy * dy  # c0, c1
        dx = cy[1] - cy[0]
        off = np.sqrt(np.einsum("ij,ij->i", outside, outside))
        value = cy[0] + fx * dx + off
        if not with_gradient:
            return value, None
        grad = np.empty_like(p)
        grad[:, 0] = dx
        grad[:, 1] = dy[0] + fx * (dy[1] - dy[0])
        dzy = dz[0::2] + fy * (dz[1::2] - dz[0::2])  # dz0, dz1
        grad[:, 2] = dzy[0] + fx * (dzy[1] - dzy[0])
        grad /= self.voxel
        clamped = outside != 0.0
        if clamped.any():  # points outside the grid box
            grad[clamped] = 0.0  # the interpolant does not change along a clamped axis
            away = off > 0.0
            grad[away] += outside[away] / off[away, None]
        return value, grad


def grid_for(vertices: np.ndarray, voxel: float, padding: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Origin (3,) metres and shape of a grid of spacing ``voxel`` over ``vertices`` (V, 3) metres plus ``padding`` metres.

    The grid is centred on the bounding box, so the margin is at least
    ``padding`` on every side (up to half a voxel more).
    """
    lo = vertices.min(0).astype(np.float64) - padding
    hi = vertices.max(0).astype(np.float64) + padding
    shape = np.maximum(np.ceil((hi - lo) / voxel).astype(np.int64) + 1, 2)
    origin = (lo + hi) / 2 - voxel * (shape - 1) / 2
    return origin, (int(shape[0]), int(shape[1]), int(shape[2]))


def grid_voxel(vertices: np.ndarray, voxel: float, padding: float, max_points: int) -> float:
    """The spacing, metres, that :func:`build_sdf` uses: ``voxel``, or coarser where the grid would exceed ``max_points``."""
    extent = vertices.max(0).astype(np.float64) - vertices.min(0) + 2 * padding
    while np.prod(np.ceil(extent / voxel) + 1) > max_points:
        voxel = max(voxel * 1.02, float(np.prod(extent) / max_points) ** (1 / 3))
        voxel = float(f"{voxel:.3g}")  # a short number: it names the cache file
    return voxel


def signed_distance(points: np.ndarray, vertices: np.ndarray, faces: np.ndarray) -> np.ndarray:
    """Exact signed distance (N,) float64 metres from points (N, 3) to a triangle mesh, negative inside.

    ``vertices`` (V, 3) metres and ``faces`` (F, 3) indices need not form a
    closed surface: the sign is the generalized winding number's (inside where
    it is ≥ ½).
    """
    p = np.ascontiguousarray(points, dtype=np.float64).reshape(-1, 3)
    if len(p) == 0:
        return np.zeros(0)
    v = np.ascontiguousarray(vertices, dtype=np.float64)
    f = np.ascontiguousarray(faces, dtype=np.int64)
    return igl.signed_distance(p, v, f, sign_type=igl.SignedDistanceType.SIGNED_DISTANCE_TYPE_WINDING_NUMBER)[0]


def build_sdf(model: ObjectModel, voxel: float = DEFAULT_VOXEL, padding: float = DEFAULT_PADDING, max_points: int = DEFAULT_MAX_POINTS) -> SignedDistanceField:
    """Sample the signed distance of ``model`` on a grid over its bounding box plus ``padding``.

    Args:
        model: the object; its mesh need not be watertight.
        voxel: grid spacing, metres (see :data:`DEFAULT_VOXEL` for why 3 mm).
        padding: margin around the bounding box, metres.
        max_points: largest grid; a model too big for it gets a coarser spacing
            (:func:`grid_voxel`), which the returned field's ``voxel`` reports.
    """
    voxel = grid_voxel(model.vertices, voxel, padding, max_points)
    origin, shape = grid_for(model.vertices, voxel, padding)
    axes = [origin[i] + voxel * np.arange(shape[i]) for i in range(3)]
    points = np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3)
    values = signed_distance(points, model.vertices, model.faces).astype(np.float32).reshape(shape)
    return SignedDistanceField(origin=origin, voxel=voxel, values=values, model_hash=model.content_hash)


def sdf_path(cache_dir, model: ObjectModel, voxel: float = DEFAULT_VOXEL, padding: float = DEFAULT_PADDING, max_points: int = DEFAULT_MAX_POINTS) -> Path:
    """``<cache>/sdf/<name>-<short hash>-<voxel>mm-pad<padding>mm.npz``, named by the spacing actually used."""
    voxel = grid_voxel(model.vertices, voxel, padding, max_points)
    name = f"{model.name}-{model.short_hash}-{voxel * 1000:g}mm-pad{padding * 1000:g}mm.npz"
    return resolve_cache_dir(cache_dir) / "sdf" / name


def save_sdf(path: Path, sdf: SignedDistanceField) -> None:
    """Write ``sdf`` to ``path`` (.npz) atomically."""
    buf = io.BytesIO()
    np.savez(buf, origin=sdf.origin, voxel=sdf.voxel, values=sdf.values, model_hash=sdf.model_hash, sign_method=SIGN_METHOD)
    atomic_write_bytes(Path(path), buf.getvalue())


def load_sdf(path: Path) -> SignedDistanceField:
    """Read a field written by :func:`save_sdf`; raises ValueError if it was signed another way."""
    with np.load(path) as z:
        if str(z["sign_method"]) != SIGN_METHOD:
            raise ValueError(f"{path} was signed by {z['sign_method']}, not {SIGN_METHOD}")
        return SignedDistanceField(z["origin"], float(z["voxel"]), z["values"], str(z["model_hash"]))


def cached_sdf(
    model: ObjectModel,
    cache_dir=None,
    voxel: float = DEFAULT_VOXEL,
    padding: float = DEFAULT_PADDING,
    max_points: int = DEFAULT_MAX_POINTS,
) -> SignedDistanceField:
    """The model's field from the cache, built and stored first if missing or damaged.

    Keyed by the model's content hash and the grid settings (:func:`build_sdf`'s
    arguments); see :func:`sdf_path`. A file that does not load, was signed
    another way or belongs to another model is rebuilt and replaced.
    """
    path = sdf_path(cache_dir, model, voxel, padding, max_points)
    if path.exists():
        try:
            sdf = load_sdf(path)
            if sdf.model_hash == model.content_hash:
                return sdf
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # damaged: rebuild
    sdf = build_sdf(model, voxel=voxel, padding=padding, max_points=max_points)
    save_sdf(path, sdf)
    return sdf
