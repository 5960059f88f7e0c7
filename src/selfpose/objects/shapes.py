"""Watertight triangle-mesh primitives with texture coordinates, for the procedural object proxies.

Every primitive returns a :class:`UVMesh`: ``vertices`` (V, 3) float64 in metres,
``faces`` (F, 3) int64 counter-clockwise seen from outside, and ``uv`` (V, 2) in
[0, 1] with v up. Texture seams duplicate vertices; duplicates are always
bit-identical in position, so merging vertices by exact position yields a closed,
consistently oriented 2-manifold with positive volume.

The texture coordinates of each primitive fill the unit square; callers place a
part into its own region of a shared texture atlas with :meth:`UVMesh.in_rect`,
and the texture painter paints that same :class:`UVRect`.

Parts that touch or overlap are joined with a real boolean union
(:func:`union`, through ``manifold3d``), which carries the texture coordinates
along and interpolates them on the new intersection curves.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

# ---------------------------------------------------------------------------------------------
# Containers
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class UVRect:
    """An axis-aligned region [u0, u1] × [v0, v1] of the unit texture square (v up)."""

    u0: float
    v0: float
    u1: float
    v1: float

    @property
    def width(self) -> float:
        return self.u1 - self.u0

    @property
    def height(self) -> float:
        return self.v1 - self.v0

    def map(self, uv: np.ndarray) -> np.ndarray:
        """Map unit-square coordinates (N, 2) into this rectangle."""
        uv = np.asarray(uv, dtype=np.float64)
        return np.stack([self.u0 + uv[:, 0] * self.width, self.v0 + uv[:, 1] * self.height], axis=1)

    def sub(self, inner: UVRect) -> UVRect:
        """``inner`` (given in this rectangle's own unit coordinates) in absolute coordinates."""
        return UVRect(
            self.u0 + inner.u0 * self.width,
            self.v0 + inner.v0 * self.height,
            self.u0 + inner.u1 * self.width,
            self.v0 + inner.v1 * self.height,
        )

    def inset(self, margin: float) -> UVRect:
        return UVRect(self.u0 + margin, self.v0 + margin, self.u1 - margin, self.v1 - margin)

    def vband(self, v0: float, v1: float) -> UVRect:
        """The horizontal band of this rectangle between relative heights ``v0`` and ``v1``."""
        return self.sub(UVRect(0.0, v0, 1.0, v1))


UNIT_RECT = UVRect(0.0, 0.0, 1.0, 1.0)


class UVMesh(NamedTuple):
    """A triangle mesh with texture coordinates; unpacks as ``vertices, faces, uv``.

    vertices: (V, 3) float64, metres. faces: (F, 3) int64, counter-clockwise from
    outside. uv: (V, 2) float64 in [0, 1], v up.
    """

    vertices: np.ndarray
    faces: np.ndarray
    uv: np.ndarray

    def transformed(self, T: np.ndarray) -> UVMesh:
        """Apply a 4×4 transform (rotation and translation, or a positive-determinant affine map)."""
        T = np.asarray(T, dtype=np.float64)
        if np.linalg.det(T[:3, :3]) <= 0:
            raise ValueError("transformed: the map must keep orientation (positive determinant)")
        return UVMesh(self.vertices @ T[:3, :3].T + T[:3, 3], self.faces, self.uv)

    def translated(self, t: Sequence[float]) -> UVMesh:
        return UVMesh(self.vertices + np.asarray(t, dtype=np.float64), self.faces, self.uv)

    def in_rect(self, rect: UVRect) -> UVMesh:
        """The same mesh with its unit-square texture coordinates placed into ``rect`` of an atlas."""
        return UVMesh(self.vertices, self.faces, rect.map(self.uv))

    def warped(self, fn: Callable[[np.ndarray], np.ndarray]) -> UVMesh:
        """Move the vertices with ``fn`` ((V, 3) → (V, 3) metres); bit-identical inputs stay identical."""
        return UVMesh(np.asarray(fn(self.vertices.copy()), dtype=np.float64), self.faces, self.uv)

    @property
    def bounds(self) -> np.ndarray:
        """(2, 3) minimum and maximum corner, metres."""
        return np.stack([self.vertices.min(0), self.vertices.max(0)])

    @property
    def extents(self) -> np.ndarray:
        return self.vertices.max(0) - self.vertices.min(0)


def concatenate(parts: Sequence[UVMesh]) -> UVMesh:
    """Put disjoint parts into one mesh (no boolean: use :func:`union` where parts touch)."""
    vs, fs, uvs = [], [], []
    offset = 0
    for p in parts:
        vs.append(p.vertices)
        fs.append(p.faces + offset)
        uvs.append(p.uv)
        offset += len(p.vertices)
    return UVMesh(np.concatenate(vs), np.concatenate(fs), np.concatenate(uvs))


def rotation(axis: str, angle: float) -> np.ndarray:
    """4×4 rotation by ``angle`` radians about the coordinate axis ``"x"``, ``"y"`` or ``"z"``."""
    c, s = np.cos(angle), np.sin(angle)
    i = "xyz".index(axis)
    j, k = (i + 1) % 3, (i + 2) % 3
    T = np.eye(4)
    T[j, j], T[j, k], T[k, j], T[k, k] = c, -s, s, c
    return T


def translation(t: Sequence[float]) -> np.ndarray:
    T = np.eye(4)
    T[:3, 3] = t
    return T


# ---------------------------------------------------------------------------------------------
# Checks
# ---------------------------------------------------------------------------------------------


def position_ids(vertices: np.ndarray) -> np.ndarray:
    """(V,) index of the first vertex with a bit-identical position, for each vertex."""
    v = np.ascontiguousarray(vertices, dtype=np.float64) + 0.0  # + 0.0 turns −0.0 into 0.0
    keys = v.view(np.dtype((np.void, v.dtype.itemsize * 3))).ravel()
    _, first, inverse = np.unique(keys, return_index=True, return_inverse=True)
    return first[inverse.ravel()]


def signed_volume(mesh: UVMesh) -> float:
    """Enclosed volume in m³ by the divergence theorem; positive for outward winding."""
    tri = mesh.vertices[mesh.faces]
    return float(np.einsum("ij,ij->i", tri[:, 0], np.cross(tri[:, 1], tri[:, 2])).sum() / 6.0)


def is_closed_manifold(mesh: UVMesh) -> bool:
    """True when, with positions merged, every directed edge appears once and its reverse once."""
    pid = position_ids(mesh.vertices)
    f = pid[mesh.faces]
    if np.any((f[:, 0] == f[:, 1]) | (f[:, 1] == f[:, 2]) | (f[:, 0] == f[:, 2])):
        return False
    a = np.concatenate([f[:, 0], f[:, 1], f[:, 2]])
    b = np.concatenate([f[:, 1], f[:, 2], f[:, 0]])
    n = np.int64(len(mesh.vertices))
    fwd = a * n + b
    if len(np.unique(fwd)) != len(fwd):
        return False
    return bool(np.all(np.isin(b * n + a, fwd)))


def smooth_path(control: np.ndarray, samples: int) -> np.ndarray:
    """(samples, D) points on a Catmull-Rom spline through the control points (K, D), ends included."""
    P = np.asarray(control, dtype=np.float64)
    ext = np.concatenate([2 * P[:1] - P[1:2], P, 2 * P[-1:] - P[-2:-1]])
    t = np.linspace(0, len(P) - 1, samples)
    k = np.minimum(t.astype(int), len(P) - 2)
    s = (t - k)[:, None]
    p0, p1, p2, p3 = ext[k], ext[k + 1], ext[k + 2], ext[k + 3]
    return 0.5 * (
        2 * p1 + (-p0 + p2) * s + (2 * p0 - 5 * p1 + 4 * p2 - p3) * s**2 + (-p0 + 3 * p1 - 3 * p2 + p3) * s**3
    )


# ---------------------------------------------------------------------------------------------
# Box
# ---------------------------------------------------------------------------------------------

# face name -> (normal axis, normal sign, (right axis, sign), (up axis, sign)); right × up = normal,
# so a texture painted upright in a face's rectangle reads correctly from outside.
BOX_FACES: dict[str, tuple[int, int, tuple[int, int], tuple[int, int]]] = {
    "+x": (0, +1, (1, +1), (2, +1)),
    "+y": (1, +1, (0, -1), (2, +1)),
    "-x": (0, -1, (1, -1), (2, +1)),
    "-y": (1, -1, (0, +1), (2, +1)),
    "+z": (2, +1, (1, +1), (0, -1)),
    "-z": (2, -1, (1, +1), (0, +1)),
}


def box_uv_layout(size: Sequence[float], pad: float = 0.012, aspect: float = 1.0) -> dict[str, UVRect]:
    """Where each face of a box of ``size`` (x, y, z metres) lies in the unit texture square.

    The four side faces form one strip that wraps around the box (+x, +y, −x, −y,
    seen from outside left to right), the top and bottom lie below it. One scale
    for all faces, so texels are square on the object once the unit square is
    mapped onto an atlas rectangle whose width is ``aspect`` times its height
    (in pixels).
    """
    X, Y, Z = (float(s) for s in size)
    W = float(aspect)  # layout frame: W wide, 1 high; ``pad`` is in units of the height
    s = min((W - 5 * pad) / (2 * (X + Y)), (1.0 - 3 * pad) / (Z + X))
    rects: dict[str, UVRect] = {}
    top = 1.0 - pad
    u = pad
    for name, w in (("+x", Y), ("+y", X), ("-x", Y), ("-y", X)):
        rects[name] = UVRect(u / W, top - s * Z, (u + s * w) / W, top)
        u += s * w + pad
    v1 = top - s * Z - pad
    u = pad
    for name in ("+z", "-z"):
        rects[name] = UVRect(u / W, v1 - s * X, (u + s * Y) / W, v1)
        u += s * Y + pad
    return rects


def section_perimeter(aspect: float = 1.0, squareness: float = 2.0, n: int = 512) -> float:
    """Perimeter of the unit-radius cross-section of :func:`revolve` (2π for a circle)."""
    pts = _section_raw(2 * np.pi * np.arange(n + 1) / n, aspect, squareness)
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def profile_length(profile: np.ndarray) -> float:
    """Arc length of a 2-D profile (N, 2), metres."""
    return float(np.linalg.norm(np.diff(np.asarray(profile, dtype=np.float64), axis=0), axis=1).sum())


def iso_rect(region: UVRect, width_m: float, height_m: float) -> UVRect:
    """The largest rectangle in ``region`` (anchored at its top left) whose texels are square
    on a chart of ``width_m`` × ``height_m`` metres, assuming a square texture."""
    scale = min(region.width / width_m, region.height / height_m)
    return UVRect(region.u0, region.v1 - scale * height_m, region.u0 + scale * width_m, region.v1)


def _symmetric_coords(half: float, radius: float, n_flat: int, n_round: int) -> np.ndarray:
    """Grid coordinates on [−half, half], exactly symmetric, dense in the rounded bands."""
    flat = half - radius
    pos = list(flat * np.arange(1, n_flat + 1) / n_flat) if flat > 0 else []
    if radius > 0:
        phi = np.linspace(0.0, np.pi / 4, n_round + 1)[1:]
        pos += list(flat + radius * np.tan(phi))
        pos[-1] = half
    elif not pos or pos[-1] != half:
        pos.append(half)
    p = np.array(pos, dtype=np.float64)
    return np.concatenate([-p[::-1], [0.0], p])


def box(
    size: Sequence[float],
    radius: float = 0.0,
    layout: dict[str, UVRect] | None = None,
    round_segments: int = 3,
    flat_segments: int = 2,
) -> UVMesh:
    """Box of ``size`` (x, y, z metres) centred at the origin; edges rounded with ``radius`` metres.

    Rounding keeps the outer extents: a grid on the box surface is pulled onto the
    surface at ``radius`` from the inner box. Each face gets the rectangle of
    ``layout`` (default :func:`box_uv_layout`) with its content upright.
    """
    size = np.asarray(size, dtype=np.float64)
    half = size / 2
    radius = float(min(radius, 0.49 * size.min()))
    layout = layout or box_uv_layout(size)
    coords = [_symmetric_coords(h, radius, flat_segments, round_segments) for h in half]
    vs, fs, uvs = [], [], []
    offset = 0
    for name, (n_ax, n_sign, (r_ax, r_sign), (t_ax, t_sign)) in BOX_FACES.items():
        # Face coordinates along its right and up directions; the lists are exactly symmetric,
        # so a position on an edge is computed bit-identically by both faces that share it.
        a, b = coords[r_ax], coords[t_ax]
        A, B = np.meshgrid(a, b, indexing="xy")  # (nb, na)
        P = np.zeros(A.shape + (3,))
        P[..., n_ax] = n_sign * half[n_ax]
        P[..., r_ax] = r_sign * A
        P[..., t_ax] = t_sign * B
        P = P.reshape(-1, 3)
        rect = layout[name]
        uv = np.stack(
            [(A.ravel() + half[r_ax]) / size[r_ax], (B.ravel() + half[t_ax]) / size[t_ax]], axis=1
        )
        na, nb = len(a), len(b)
        idx = np.arange(na * nb).reshape(nb, na)
        q0, q1 = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
        q2, q3 = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
        f = np.concatenate([np.stack([q0, q1, q2], 1), np.stack([q0, q2, q3], 1)])
        vs.append(P)
        fs.append(f + offset)
        uvs.append(rect.map(uv))
        offset += len(P)
    V = np.concatenate(vs)
    if radius > 0:
        inner = half - radius
        q = np.clip(V, -inner, inner)
        d = V - q
        V = q + radius * d / np.linalg.norm(d, axis=1, keepdims=True)
    return UVMesh(V, np.concatenate(fs), np.concatenate(uvs))


# ---------------------------------------------------------------------------------------------
# Surfaces of revolution
# ---------------------------------------------------------------------------------------------


def profile_arclength(profile: np.ndarray) -> np.ndarray:
    """(N,) cumulative arc length along a 2-D profile (N, 2), normalised to [0, 1]."""
    p = np.asarray(profile, dtype=np.float64)
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(p, axis=0), axis=1))])
    return s / s[-1]


def _section_raw(theta: np.ndarray, aspect: float, squareness: float) -> np.ndarray:
    c, s = np.cos(theta), np.sin(theta)
    if squareness != 2.0:
        e = 2.0 / squareness
        c = np.sign(c) * np.abs(c) ** e
        s = np.sign(s) * np.abs(s) ** e
    return np.stack([c, aspect * s], axis=1)


def _section(theta: np.ndarray, aspect: float, squareness: float) -> np.ndarray:
    """(n, 2) points of the unit cross-section at parameters ``theta`` (fractions of a turn × 2π).

    A circle for aspect 1 and squareness 2; otherwise an ellipse or superellipse
    reparametrised by arc length, so that texture u is proportional to distance
    around the object and a label stays undistorted on a flat-sided can.
    """
    if aspect == 1.0 and squareness == 2.0:
        return _section_raw(theta, 1.0, 2.0)
    dense = np.linspace(0.0, 2 * np.pi, 4097)
    pts = _section_raw(dense, aspect, squareness)
    arc = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(pts, axis=0), axis=1))])
    target = np.asarray(theta) / (2 * np.pi) * arc[-1]
    return _section_raw(np.interp(target, arc, dense), aspect, squareness)


def revolve(
    profile: np.ndarray,
    segments: int = 64,
    v: np.ndarray | None = None,
    aspect: float | np.ndarray = 1.0,
    squareness: float | np.ndarray = 2.0,
) -> UVMesh:
    """Solid of revolution about z from a closed profile (N, 2) of (radius, z) in metres.

    The profile runs from a point on the axis at the bottom, around the outside of
    the (r, z) region counter-clockwise, back to a point on the axis at the top:
    ``r[0] == r[-1] == 0`` and ``r > 0`` in between. A bowl's profile goes up the
    outer wall, over the rim and down the inner wall. ``aspect`` scales y against
    x and ``squareness`` > 2 turns the circular cross-section into a rounded
    rectangle (superellipse), for flattened bottles and rectangular cans; both may
    be given per profile point (N,) so a flat bottle can end in a round neck.

    UV: u = angle / 2π from +x counter-clockwise (one seam at +x), v = ``v`` per
    profile point (default: normalised arc length).
    """
    p = np.asarray(profile, dtype=np.float64)
    if p.ndim != 2 or p.shape[1] != 2 or len(p) < 3:
        raise ValueError("revolve: profile must be (N, 2) with N >= 3")
    if p[0, 0] != 0 or p[-1, 0] != 0 or np.any(p[1:-1, 0] <= 0):
        raise ValueError("revolve: profile must start and end on the axis (r = 0) and stay off it between")
    closed = np.concatenate([p, p[:1]])
    area2 = float(np.sum(closed[:-1, 0] * closed[1:, 1] - closed[1:, 0] * closed[:-1, 1]))
    if area2 <= 0:
        raise ValueError("revolve: profile runs clockwise in (r, z); go up the outside, i.e. reverse it")
    vv = profile_arclength(p) if v is None else np.asarray(v, dtype=np.float64)
    n = int(segments)
    theta = 2 * np.pi * np.arange(n) / n
    rings = p[1:-1]
    nr = len(rings)
    asp = np.broadcast_to(np.asarray(aspect, dtype=np.float64), (len(p),))[1:-1]
    sq = np.broadcast_to(np.asarray(squareness, dtype=np.float64), (len(p),))[1:-1]
    sec = np.stack([_section(theta, a, q) for a, q in zip(asp, sq)])  # (nr, n, 2)
    sec = np.concatenate([sec, sec[:, :1]], axis=1)  # seam column: bit-identical copy of column 0
    ring_xyz = np.zeros((nr, n + 1, 3))
    ring_xyz[..., 0] = rings[:, None, 0] * sec[..., 0]
    ring_xyz[..., 1] = rings[:, None, 0] * sec[..., 1]
    ring_xyz[..., 2] = rings[:, None, 1]
    ring_uv = np.stack(np.broadcast_arrays(np.arange(n + 1)[None, :] / n, vv[1:-1, None]), axis=-1)
    bottom = np.tile([0.0, 0.0, p[0, 1]], (n, 1))
    top = np.tile([0.0, 0.0, p[-1, 1]], (n, 1))
    pole_u = (np.arange(n) + 0.5) / n
    V = np.concatenate([bottom, ring_xyz.reshape(-1, 3), top])
    UV = np.concatenate(
        [
            np.stack([pole_u, np.full(n, vv[0])], 1),
            ring_uv.reshape(-1, 2),
            np.stack([pole_u, np.full(n, vv[-1])], 1),
        ]
    )
    ring0 = n
    idx = ring0 + np.arange(nr * (n + 1)).reshape(nr, n + 1)
    j = np.arange(n)
    faces = [np.stack([j, idx[0, j + 1], idx[0, j]], 1)]
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    top0 = ring0 + nr * (n + 1)
    faces.append(np.stack([idx[-1, j], idx[-1, j + 1], top0 + j], 1))
    return UVMesh(V, np.concatenate(faces).astype(np.int64), UV)


def profile_band(profile: np.ndarray, v: np.ndarray, mask: np.ndarray) -> tuple[float, float]:
    """(v_min, v_max) over the profile points selected by ``mask`` (N,), e.g. a can's straight side."""
    sel = np.asarray(v)[np.asarray(mask, dtype=bool)]
    return float(sel.min()), float(sel.max())


def profile_v_at_height(profile: np.ndarray, v: np.ndarray, z: float) -> float:
    """Texture v where the profile first rises through height ``z`` (metres): on the outer wall."""
    p = np.asarray(profile, dtype=np.float64)
    z0, z1 = p[:-1, 1], p[1:, 1]
    hit = np.flatnonzero((z1 > z0) & (z0 <= z) & (z <= z1))
    if len(hit) == 0:
        raise ValueError(f"profile never rises through z = {z}")
    i = hit[0]
    return float(v[i] + (z - z0[i]) / (z1[i] - z0[i]) * (v[i + 1] - v[i]))


def cylinder(radius: float, height: float, segments: int = 64) -> UVMesh:
    """Closed cylinder about z centred at the origin, metres."""
    h = height / 2
    return revolve(np.array([[0.0, -h], [radius, -h], [radius, h], [0.0, h]]), segments)


def rounded_profile(points: Sequence[tuple[float, float]], radii: Sequence[float], arc_segments: int = 4) -> np.ndarray:
    """A polyline (N, 2) with its interior corners replaced by circular arcs of the given radii (metres).

    ``radii`` has one entry per point; the end points' entries are ignored. A zero
    radius keeps the corner sharp. Used to give rims, shoulders and lips a round edge.
    """
    P = np.asarray(points, dtype=np.float64)
    out = [P[0]]
    for i in range(1, len(P) - 1):
        r = float(radii[i])
        if r <= 0:
            out.append(P[i])
            continue
        a, b, c = P[i - 1], P[i], P[i + 1]
        d1 = (a - b) / np.linalg.norm(a - b)
        d2 = (c - b) / np.linalg.norm(c - b)
        cosang = np.clip(np.dot(d1, d2), -1.0, 1.0)
        ang = np.arccos(cosang)
        if ang > np.pi - 1e-6:
            out.append(b)
            continue
        t = r / np.tan(ang / 2)
        t = min(t, 0.45 * np.linalg.norm(a - b), 0.45 * np.linalg.norm(c - b))
        r_eff = t * np.tan(ang / 2)
        p1, p2 = b + d1 * t, b + d2 * t
        bis = d1 + d2
        bis /= np.linalg.norm(bis)
        centre = b + bis * (r_eff / np.sin(ang / 2))
        a1 = np.arctan2(*(p1 - centre)[::-1])
        a2 = np.arctan2(*(p2 - centre)[::-1])
        da = (a2 - a1 + np.pi) % (2 * np.pi) - np.pi
        for k in range(arc_segments + 1):
            ang_k = a1 + da * k / arc_segments
            out.append(centre + r_eff * np.array([np.cos(ang_k), np.sin(ang_k)]))
    out.append(P[-1])
    return np.array(out)


# ---------------------------------------------------------------------------------------------
# Tubes
# ---------------------------------------------------------------------------------------------


def tube(
    path: np.ndarray,
    radius: float | np.ndarray,
    segments: int = 24,
    aspect: float | np.ndarray = 1.0,
    normal: Sequence[float] | None = None,
    round_caps: int = 0,
) -> UVMesh:
    """A closed tube of circular (or elliptical) cross-section swept along a 3-D curve.

    path: (N, 3) metres. radius: scalar or (N,) metres (tapering). aspect: the
    cross-section's second semi-axis as a fraction of ``radius`` (scalar or (N,)).
    The first semi-axis follows ``normal`` (transported along the curve without
    twisting); the second is tangent × normal. The ends are closed with flat caps,
    or with ``round_caps`` extra rings that shrink the end into a dome.

    UV: u around the section, v along the curve's arc length.
    """
    P = np.asarray(path, dtype=np.float64)
    N = len(P)
    r = np.broadcast_to(np.asarray(radius, dtype=np.float64), (N,)).copy()
    asp = np.broadcast_to(np.asarray(aspect, dtype=np.float64), (N,)).copy()
    T = np.gradient(P, axis=0)
    T /= np.linalg.norm(T, axis=1, keepdims=True)
    n0 = np.array(normal if normal is not None else [0.0, 0.0, 1.0], dtype=np.float64)
    n0 = n0 - np.dot(n0, T[0]) * T[0]
    if np.linalg.norm(n0) < 1e-9:
        n0 = np.cross(T[0], [1.0, 0.0, 0.0])
    Nrm = np.zeros_like(P)
    Nrm[0] = n0 / np.linalg.norm(n0)
    for i in range(1, N):
        m = Nrm[i - 1] - np.dot(Nrm[i - 1], T[i]) * T[i]
        Nrm[i] = m / np.linalg.norm(m)
    B = np.cross(T, Nrm)
    if round_caps > 0:
        # Dome ends: extra rings beyond each end on a quarter circle of the end's radius.
        phis = np.linspace(0, np.pi / 2, round_caps + 2)[1:-1]

        def dome(end: int, sign: float) -> tuple[np.ndarray, np.ndarray]:
            pts = P[end] + sign * np.sin(phis)[:, None] * r[end] * T[end]
            return pts, r[end] * np.cos(phis)

        sp, sr = dome(0, -1.0)
        ep, er = dome(N - 1, +1.0)
        pole0, pole1 = P[0] - T[0] * r[0], P[-1] + T[-1] * r[-1]
        k0, k1 = len(sp), len(ep)
        P = np.concatenate([sp[::-1], P, ep])
        r = np.concatenate([sr[::-1], r, er])
        asp = np.concatenate([np.full(k0, asp[0]), asp, np.full(k1, asp[-1])])
        Nrm = np.concatenate([np.repeat(Nrm[:1], k0, 0), Nrm, np.repeat(Nrm[-1:], k1, 0)])
        B = np.concatenate([np.repeat(B[:1], k0, 0), B, np.repeat(B[-1:], k1, 0)])
    else:
        pole0, pole1 = P[0], P[-1]
    M = len(P)
    n = int(segments)
    phi = 2 * np.pi * np.arange(n) / n
    cphi, sphi = np.cos(phi), np.sin(phi)
    ring = (
        P[:, None, :]
        + (r[:, None] * cphi[None, :])[..., None] * Nrm[:, None, :]
        + (r[:, None] * asp[:, None] * sphi[None, :])[..., None] * B[:, None, :]
    )
    ring = np.concatenate([ring, ring[:, :1]], axis=1)  # seam column, bit-identical
    s = np.concatenate([[0.0], np.cumsum(np.linalg.norm(np.diff(P, axis=0), axis=1))])
    s = s / s[-1]
    ring_uv = np.stack(np.broadcast_arrays(np.arange(n + 1)[None, :] / n, s[:, None]), axis=-1)
    pole_u = (np.arange(n) + 0.5) / n
    V = np.concatenate([np.tile(pole0, (n, 1)), ring.reshape(-1, 3), np.tile(pole1, (n, 1))])
    UV = np.concatenate(
        [np.stack([pole_u, np.zeros(n)], 1), ring_uv.reshape(-1, 2), np.stack([pole_u, np.ones(n)], 1)]
    )
    idx = n + np.arange(M * (n + 1)).reshape(M, n + 1)
    j = np.arange(n)
    faces = [np.stack([j, idx[0, j + 1], idx[0, j]], 1)]
    a, b = idx[:-1, :-1].ravel(), idx[:-1, 1:].ravel()
    c, d = idx[1:, 1:].ravel(), idx[1:, :-1].ravel()
    faces += [np.stack([a, b, c], 1), np.stack([a, c, d], 1)]
    top0 = n + M * (n + 1)
    faces.append(np.stack([idx[-1, j], idx[-1, j + 1], top0 + j], 1))
    return UVMesh(V, np.concatenate(faces).astype(np.int64), UV)


# ---------------------------------------------------------------------------------------------
# Extrusions
# ---------------------------------------------------------------------------------------------


def extrude(
    polygon,
    thickness: float,
    z_center: float = 0.0,
    uv_bounds: Sequence[float] | None = None,
) -> UVMesh:
    """Prism of a 2-D polygon (with holes) in the xy plane, ``thickness`` metres along z.

    polygon: a ``shapely`` Polygon or MultiPolygon in metres. UV is a planar
    projection of (x, y) over ``uv_bounds`` = (xmin, ymin, xmax, ymax) metres
    (default: the polygon's bounds), the same on top, bottom and side walls, so
    parts extruded with shared bounds paint from one top-view image.
    """
    import mapbox_earcut
    from shapely.geometry import MultiPolygon, Polygon
    from shapely.geometry.polygon import orient

    polys = list(polygon.geoms) if isinstance(polygon, MultiPolygon) else [polygon]
    bounds = np.asarray(uv_bounds if uv_bounds is not None else polygon.bounds, dtype=np.float64)
    z0, z1 = z_center - thickness / 2, z_center + thickness / 2
    vs, fs = [], []
    offset = 0
    for poly in polys:
        if not isinstance(poly, Polygon) or poly.is_empty:
            continue
        if not poly.is_valid:
            raise ValueError("extrude: the polygon is not valid (self-intersecting or degenerate)")
        poly = orient(poly, sign=1.0)  # exterior counter-clockwise, holes clockwise
        rings = [np.asarray(poly.exterior.coords)[:-1]] + [np.asarray(h.coords)[:-1] for h in poly.interiors]
        pts2 = np.concatenate(rings)
        ends = np.cumsum([len(rg) for rg in rings]).astype(np.uint32)
        tri = np.asarray(mapbox_earcut.triangulate_float64(pts2, ends), dtype=np.int64).reshape(-1, 3)
        t = pts2[tri]
        area = (t[:, 1, 0] - t[:, 0, 0]) * (t[:, 2, 1] - t[:, 0, 1]) - (t[:, 2, 0] - t[:, 0, 0]) * (t[:, 1, 1] - t[:, 0, 1])
        tri[area < 0] = tri[area < 0][:, ::-1]
        m = len(pts2)
        bottom = np.column_stack([pts2, np.full(m, z0)])
        top = np.column_stack([pts2, np.full(m, z1)])
        faces = [tri + m, tri[:, ::-1]]
        start = 0
        for rg in rings:
            k = np.arange(len(rg))
            i0 = start + k
            i1 = start + (k + 1) % len(rg)
            faces.append(np.stack([i0, i1, i1 + m], 1))
            faces.append(np.stack([i0, i1 + m, i0 + m], 1))
            start += len(rg)
        vs.append(np.concatenate([bottom, top]))
        fs.append(np.concatenate(faces) + offset)
        offset += 2 * m
    V = np.concatenate(vs)
    uv = np.stack(
        [(V[:, 0] - bounds[0]) / (bounds[2] - bounds[0]), (V[:, 1] - bounds[1]) / (bounds[3] - bounds[1])], 1
    )
    return UVMesh(V, np.concatenate(fs), np.clip(uv, 0.0, 1.0))


def extrude_along(axis: str, polygon, thickness: float, center: float = 0.0, uv_bounds=None) -> UVMesh:
    """:func:`extrude` with the extrusion direction along ``axis``.

    ``"z"``: polygon coordinates are (x, y). ``"x"``: (y, z), thickness along x.
    ``"y"``: (z, x), thickness along y (both cyclic, so orientation is kept).
    """
    m = extrude(polygon, thickness, center, uv_bounds)
    if axis == "z":
        return m
    perm = {"x": [2, 0, 1], "y": [1, 2, 0]}[axis]
    V = np.zeros_like(m.vertices)
    V[:, perm] = m.vertices
    return UVMesh(V, m.faces, m.uv)


# ---------------------------------------------------------------------------------------------
# Boolean union
# ---------------------------------------------------------------------------------------------


class MeshBuildError(RuntimeError):
    """A mesh operation produced something that is not a closed, oriented manifold."""


def _to_manifold(mesh: UVMesh):
    import manifold3d

    pid = position_ids(mesh.vertices)
    src = np.flatnonzero(pid != np.arange(len(pid)))
    props = np.ascontiguousarray(np.hstack([mesh.vertices, mesh.uv]), dtype=np.float64)
    m = manifold3d.Manifold(
        manifold3d.Mesh64(
            vert_properties=props,
            tri_verts=np.ascontiguousarray(mesh.faces, dtype=np.uint64),
            merge_from_vert=src.astype(np.uint64),
            merge_to_vert=pid[src].astype(np.uint64),
        )
    )
    if m.status() != manifold3d.Error.NoError:
        raise MeshBuildError(f"part is not a closed manifold ({m.status()})")
    return m


def union(parts: Sequence[UVMesh]) -> UVMesh:
    """Boolean union of closed parts; UVs are carried through and interpolated on new edges."""
    import manifold3d

    if len(parts) == 1:
        return parts[0]
    result = manifold3d.Manifold.batch_boolean([_to_manifold(p) for p in parts], manifold3d.OpType.Add)
    if result.status() != manifold3d.Error.NoError or result.is_empty():
        raise MeshBuildError(f"union failed ({result.status()})")
    return _from_manifold(result)


def _from_manifold(result) -> UVMesh:
    out = result.to_mesh64()
    props = np.asarray(out.vert_properties, dtype=np.float64)
    faces = np.asarray(out.tri_verts, dtype=np.int64)
    # Compact: the output may list property vertices that no triangle uses.
    used = np.unique(faces)
    remap = np.full(len(props), -1, dtype=np.int64)
    remap[used] = np.arange(len(used))
    props = props[used]
    return UVMesh(props[:, :3].copy(), remap[faces], np.clip(props[:, 3:5], 0.0, 1.0))


def difference(solid: UVMesh, cutters: Sequence[UVMesh]) -> UVMesh:
    """``solid`` minus the union of ``cutters`` (a cup's cavity); the cut surface keeps the cutters' UVs."""
    import manifold3d

    result = manifold3d.Manifold.batch_boolean(
        [_to_manifold(solid)] + [_to_manifold(c) for c in cutters], manifold3d.OpType.Subtract
    )
    if result.status() != manifold3d.Error.NoError or result.is_empty():
        raise MeshBuildError(f"difference failed ({result.status()})")
    return _from_manifold(result)


# ---------------------------------------------------------------------------------------------
# Finishing
# ---------------------------------------------------------------------------------------------


def fit_to_size(mesh: UVMesh, size: Sequence[float], max_change: float = 0.1) -> tuple[UVMesh, np.ndarray]:
    """Centre the bounding box at the origin and scale each axis so the extents equal ``size``.

    Returns the mesh and the (3,) scale factors. The hand-built shapes are drawn to
    the declared size already; this only removes the last few per cent of
    discretisation and rounding error, and refuses larger corrections.
    """
    size = np.asarray(size, dtype=np.float64)
    lo, hi = mesh.vertices.min(0), mesh.vertices.max(0)
    scale = size / (hi - lo)
    if np.any(np.abs(scale - 1) > max_change):
        raise MeshBuildError(f"shape extents {np.round(hi - lo, 4)} m are far from the declared {size} m")
    V = (mesh.vertices - (lo + hi) / 2) * scale
    return UVMesh(V, mesh.faces, mesh.uv), scale


def crease_normals(mesh: UVMesh, crease_deg: float = 40.0) -> tuple[UVMesh, np.ndarray]:
    """Vertex normals that are smooth across soft edges and split at creases.

    For each corner of each triangle the normal is the area-weighted mean of the
    normals of the triangles around the same position whose normal is within
    ``crease_deg`` of the corner's own triangle; this also smooths across texture
    seams. Vertices whose corners disagree are duplicated. Returns the new mesh and
    its (V', 3) unit normals.
    """
    V, F, UV = mesh
    tri = V[F]
    fn = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    length = np.linalg.norm(fn, axis=1, keepdims=True)
    fu = fn / np.maximum(length, 1e-30)
    pid = position_ids(V)
    corner_p = pid[F].ravel()
    n_corners = len(corner_p)
    order = np.argsort(corner_p, kind="stable")
    sp = corner_p[order]
    starts = np.flatnonzero(np.concatenate([[True], sp[1:] != sp[:-1]]))
    sizes = np.diff(np.concatenate([starts, [n_corners]]))
    group = np.repeat(np.arange(len(starts)), sizes)  # group of each sorted corner
    rep = sizes[group]
    a = np.repeat(np.arange(n_corners), rep)
    first = np.repeat(np.cumsum(rep) - rep, rep)
    b = starts[group[a]] + (np.arange(len(a)) - first)
    ca, cb = order[a], order[b]
    fa, fb = ca // 3, cb // 3
    ok = np.einsum("ij,ij->i", fu[fa], fu[fb]) >= np.cos(np.radians(crease_deg))
    acc = np.zeros((n_corners, 3))
    np.add.at(acc, ca[ok], fn[fb[ok]])
    nrm = acc / np.maximum(np.linalg.norm(acc, axis=1, keepdims=True), 1e-30)
    # A new vertex per (old vertex, normal) pair.
    vid = F.ravel()
    q = np.round(nrm * 2e4).astype(np.int64)
    keys = np.column_stack([vid, q])
    _, first_idx, inverse = np.unique(keys, axis=0, return_index=True, return_inverse=True)
    inverse = inverse.ravel()
    new_v = vid[first_idx]
    new_mesh = UVMesh(V[new_v], inverse.reshape(-1, 3).astype(np.int64), UV[new_v])
    return new_mesh, nrm[first_idx]
