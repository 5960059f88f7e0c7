"""Parallel-jaw grasps of an object model, computed once offline (paper III-D, Fig. 7).

The robot grasps an object by transforming grasps stored in the object frame
with the object's estimated pose (:func:`grasps_in_base`), then choosing one
that is reachable and collision-free. The grasps are sampled here, per model,
and cached by the model's content hash (:func:`object_grasps`).

Method (antipodal sampling with a hand collision filter):

1. Sample points on the surface (area-weighted) with their outward face normals.
2. From each, cast a ray along the inward normal through the object; its first
   hit is the opposite contact. Keep pairs whose distance fits the opened
   hand and whose normals both lie within the friction cone (half-angle
   atan μ) of the line between them: the pair can be squeezed without
   slipping (Nguyen 1988).
3. For each pair, try several approach directions perpendicular to the closing
   line (rotations about it) and keep those where a box model of the Panda
   hand (:class:`PandaHand`: palm and two fingers, from the URDF's collision
   meshes) is free of the object, the fingers opened a little wider than the
   contacts and swept closed until just short of them: the fingers reach the
   contacts and touch nothing on the way.
4. Rank by antipodal quality, placing last the grasps whose fingertips would
   poke out past the far side of the object (into a table it stands on), and
   keep ``count`` diverse ones by farthest-point thinning on grasp poses.

The collision test samples each box's surface on a grid of spacing ``h`` and
asks the object's signed distance field (:mod:`selfpose.estimation.sdf`) for
more than ``h/√2`` plus the field's interpolation error at every sample. The
field is 1-Lipschitz, so then no point of the box's surface is inside or on the
object; a box that the object's surface does not cross either holds the whole
object or is free of it, and the first is ruled out by testing the mesh's
vertices. The test is conservative: a box passes only with that margin.

Frames: a grasp is the pose ``T_obj_grasp`` of the Panda's ``panda_grasptarget``
link (in pybullet_data's ``franka_panda/panda.urdf``: the ``panda_hand`` frame
moved 0.105 m along its z axis, between the fingertips). Its z axis is the
approach direction (from the hand into the object) and the fingers close along
its y axis (``panda_finger_joint1`` slides along +y of the hand,
``panda_finger_joint2`` along −y). The contacts sit at (0, ±width/2, 0). The
hand is symmetric under a half turn about z, so ``T_obj_grasp @ Rz(π)`` is the
same grasp.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from collections.abc import Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from selfpose.cache import atomic_write_bytes, resolve_cache_dir
from selfpose.estimation.sdf import DEFAULT_PADDING, DEFAULT_VOXEL, SignedDistanceField, build_sdf, cached_sdf
from selfpose.geometry import make_transform, transform_points
from selfpose.objects.model import ObjectModel
from selfpose.rotations import rot_y, rot_z, rotation_angle, rotation_between

GRASP_VERSION = "antipodal-1"
"""Names the sampling method in the cache key; bump it whenever the algorithm changes."""


@dataclass(frozen=True)
class PandaHand:
    """A box model of the Franka hand, with dimensions from pybullet_data's ``franka_panda`` URDF.

    All lengths are metres in the ``panda_hand`` frame (z towards the fingertips,
    y the closing axis). Each box bounds the corresponding collision mesh
    (``meshes/collision/hand.obj``, ``finger.obj``).

    Attributes:
        grasp_target_z: origin of ``panda_grasptarget`` on the hand's z axis (joint ``panda_grasptarget_hand``).
        finger_joint_z: origin of both finger joints on the hand's z axis (``panda_finger_joint1/2``).
        max_opening: distance between the fingers fully open (2 × the joints' 0.04 m upper limit).
        finger_half_width: half the finger's extent along x.
        finger_thickness: the finger's extent along y, outward from its inner (contact) face.
        finger_length: the finger's extent along z, from its joint to its tip.
        palm_half_width: half the hand's extent along x.
        palm_half_length: half the hand's extent along y.
        palm_z: (bottom, top) of the hand along z; the top is where the fingers leave it.
    """

    grasp_target_z: float = 0.105
    finger_joint_z: float = 0.0584
    max_opening: float = 0.08
    finger_half_width: float = 0.0105
    finger_thickness: float = 0.0264
    finger_length: float = 0.0538
    palm_half_width: float = 0.0316
    palm_half_length: float = 0.104
    palm_z: tuple[float, float] = (-0.0259, 0.066)

    @property
    def finger_z(self) -> tuple[float, float]:
        """(root, tip) of the fingers along the grasp frame's z axis, metres (the tip is ahead of the contacts)."""
        root = self.finger_joint_z - self.grasp_target_z
        return root, root + self.finger_length

    @property
    def palm_box(self) -> tuple[np.ndarray, np.ndarray]:
        """Lower and upper corners (3,) of the palm box in the grasp frame, metres."""
        lo = np.array([-self.palm_half_width, -self.palm_half_length, self.palm_z[0] - self.grasp_target_z])
        hi = np.array([self.palm_half_width, self.palm_half_length, self.palm_z[1] - self.grasp_target_z])
        return lo, hi


@dataclass(frozen=True)
class GraspSettings:
    """Everything that decides which grasps :func:`sample_grasps` returns (and so the cache key).

    Attributes:
        hand: the gripper's box model.
        friction: Coulomb friction coefficient μ between fingers and object; the
            friction cone's half-angle is atan μ (26.6° for 0.5).
        contact_samples: surface points drawn as first contacts.
        approaches: approach directions tried per contact pair, evenly spaced
            about the closing line (with a random phase per pair).
        min_width: narrowest contact distance kept, metres (thinner features are sheet-like).
        opening_clearance: how much wider than its contact each finger opens
            before closing, metres; grasps are at most ``max_opening − 2 × this`` wide.
        contact_tolerance: along the closing line, the slab in front of each
            contact that the fingers' sweep need not find empty, metres (the
            surface curving or tilting away from a flat pad).
        ray_offset: start of the ray behind the first contact, metres, so it does not hit its own face.
        finger_spacing: grid spacing of the samples on the finger boxes, metres.
        palm_spacing: grid spacing of the samples on the palm box, metres.
        sdf_voxel: spacing of the object's signed distance field, metres.
        sdf_error: allowance for the field's interpolation error, metres
            (≤ 0.82 mm at 3 mm spacing, see :data:`selfpose.estimation.sdf.DEFAULT_VOXEL`).
        pool_factor: the best ``pool_factor × count`` candidates are thinned to ``count``.
        rotation_weight: metres per radian when comparing grasp poses for thinning.
        coarse_factor: how much coarser the first pass of the collision test samples the boxes.
        batch: candidates tested per vectorised collision batch (bounds memory).
    """

    hand: PandaHand = field(default_factory=PandaHand)
    friction: float = 0.5
    contact_samples: int = 600
    approaches: int = 12
    min_width: float = 0.002
    opening_clearance: float = 0.003
    contact_tolerance: float = 0.005
    ray_offset: float = 1e-4
    finger_spacing: float = 0.002
    palm_spacing: float = 0.005
    sdf_voxel: float = DEFAULT_VOXEL
    sdf_error: float = 0.001
    pool_factor: int = 4
    rotation_weight: float = 0.05
    coarse_factor: float = 3.0
    batch: int = 256

    @property
    def cone_half_angle(self) -> float:
        """Half-angle of the friction cone, radians."""
        return float(np.arctan(self.friction))

    @property
    def max_width(self) -> float:
        """Widest contact distance a grasp may have, metres."""
        return self.hand.max_opening - 2 * self.opening_clearance

    def key(self) -> str:
        """Short hex digest of the settings and :data:`GRASP_VERSION`, for cache file names."""
        text = json.dumps({"version": GRASP_VERSION, **asdict(self)}, sort_keys=True)
        return hashlib.sha256(text.encode()).hexdigest()[:12]


@dataclass(frozen=True, eq=False)
class Grasp:
    """One parallel-jaw grasp in the object frame.

    Attributes:
        T_obj_grasp: (4, 4) pose of the Panda's grasp frame (``panda_grasptarget``)
            in the object frame, metres; z is the approach direction, y the closing axis.
        width: distance between the two contacts, metres (≤ the hand's 0.08 m stroke);
            open the hand wider than this before approaching.
        quality: antipodal quality in [0, 1]: 1 − (larger angle between a contact
            normal and the closing line) / (friction cone half-angle); 1 when both
            normals lie along the line.
    """

    T_obj_grasp: np.ndarray
    width: float
    quality: float

    @property
    def contacts(self) -> np.ndarray:
        """(2, 3) the contact points in the object frame, metres: at (0, ∓width/2, 0) of the grasp frame."""
        local = np.array([[0.0, -self.width / 2, 0.0], [0.0, self.width / 2, 0.0]])
        return transform_points(self.T_obj_grasp, local)


# -- sampling --------------------------------------------------------------------------------


def surface_samples(vertices: np.ndarray, faces: np.ndarray, count: int, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Area-weighted random points on a triangle mesh.

    Args:
        vertices: (V, 3) metres; faces: (F, 3) indices, counter-clockwise seen from outside.
        count: number of points.

    Returns:
        points (count, 3) metres, outward unit face normals (count, 3), face indices (count,).
    """
    tri = np.asarray(vertices, dtype=np.float64)[faces]
    cross = np.cross(tri[:, 1] - tri[:, 0], tri[:, 2] - tri[:, 0])
    area = np.linalg.norm(cross, axis=1)
    keep = area > 0
    face = rng.choice(np.flatnonzero(keep), size=count, p=area[keep] / area[keep].sum())
    u, v = rng.random(count), rng.random(count)
    flip = u + v > 1  # fold the unit square onto the triangle: uniform over its area
    u, v = np.where(flip, 1 - u, u), np.where(flip, 1 - v, v)
    t = tri[face]
    points = t[:, 0] + u[:, None] * (t[:, 1] - t[:, 0]) + v[:, None] * (t[:, 2] - t[:, 0])
    normals = cross[face] / area[face, None]
    return points, normals, face


def antipodal_pairs(model: ObjectModel, count: int, settings: GraspSettings, rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Contact pairs that a parallel jaw can squeeze without slipping.

    Returns:
        first (P, 3) and second (P, 3) contacts in the object frame, metres, and
        their antipodal quality (P,) in [0, 1] (see :class:`Grasp`).
    """
    mesh = model.to_trimesh()
    p1, n1, _ = surface_samples(model.vertices, model.faces, count, rng)
    origins = p1 - settings.ray_offset * n1
    hits, ray, tri = mesh.ray.intersects_location(origins, -n1, multiple_hits=False)
    if len(hits) == 0:
        return np.zeros((0, 3)), np.zeros((0, 3)), np.zeros(0)
    p1, n1 = p1[ray], n1[ray]
    n2 = mesh.face_normals[tri]
    line = hits - p1
    width = np.linalg.norm(line, axis=1)
    d = line / np.maximum(width, np.finfo(float).tiny)[:, None]
    # The first finger pushes along +d, against the outward normal n1; the second along −d, against n2.
    angle1 = np.arccos(np.clip(-np.einsum("ij,ij->i", n1, d), -1.0, 1.0))
    angle2 = np.arccos(np.clip(np.einsum("ij,ij->i", n2, d), -1.0, 1.0))
    worst = np.maximum(angle1, angle2)
    cone = settings.cone_half_angle
    ok = (width >= settings.min_width) & (width <= settings.max_width) & (worst <= cone)
    return p1[ok], hits[ok], 1.0 - worst[ok] / cone


def grasp_frames(first: np.ndarray, second: np.ndarray, approaches: int, rng: np.random.Generator) -> np.ndarray:
    """Grasp poses T_obj_grasp (P, A, 4, 4) for contact pairs (P, 3) + (P, 3), metres.

    Origin at the pairs' midpoint, y along first → second, and the frame turned
    about that y axis through ``approaches`` evenly spaced angles (with a
    random phase per pair), so the approach z sweeps the plane ⟂ y.
    """
    y = second - first
    to_line = rotation_between(np.array([0.0, 1.0, 0.0]), y)  # (P, 3, 3): e_y onto the closing line
    steps = max(approaches, 1)
    angle = 2 * np.pi * (rng.random(len(y))[:, None] + np.arange(approaches)[None, :]) / steps  # (P, A)
    R = to_line[:, None] @ rot_y(angle)
    centre = np.broadcast_to(((first + second) / 2)[:, None], R.shape[:2] + (3,))
    return make_transform(R, centre)


# -- the hand's collision test ---------------------------------------------------------------


def box_surface_grid(lo: np.ndarray, hi: np.ndarray, spacing: float) -> np.ndarray:
    """Points (P, 3) on the surface of the box [lo, hi] (corners (3,), metres), no farther than ``spacing`` apart along each axis."""
    lo, hi = np.asarray(lo, dtype=np.float64), np.asarray(hi, dtype=np.float64)
    n = np.maximum(np.ceil((hi - lo) / spacing).astype(int) + 1, 2)
    idx = np.stack(np.meshgrid(*(np.arange(k) for k in n), indexing="ij"), -1).reshape(-1, 3)
    idx = idx[((idx == 0) | (idx == n - 1)).any(axis=1)]
    return lo + idx / (n - 1) * (hi - lo)


def hand_boxes(width: float, settings: GraspSettings) -> list[tuple[np.ndarray, np.ndarray]]:
    """The boxes (lo, hi) (3,) in the grasp frame, metres, that must be free for a grasp of contact distance ``width``.

    Palm, then each finger's sweep: from its open position (the contact plus
    ``opening_clearance``) to ``contact_tolerance`` short of the contact.
    """
    hand = settings.hand
    root, tip = hand.finger_z
    outer = width / 2 + settings.opening_clearance + hand.finger_thickness
    inner = width / 2 + settings.contact_tolerance
    w = hand.finger_half_width
    boxes = [hand.palm_box]
    boxes.append((np.array([-w, inner, root]), np.array([w, outer, tip])))
    boxes.append((np.array([-w, -outer, root]), np.array([w, -inner, tip])))
    return boxes


@dataclass(frozen=True, eq=False)
class _BoxSamples:
    """Surface samples of one hand box in the grasp frame, for a contact distance of 0.

    ``points`` (P, 3) metres; ``side`` in {−1, 0, +1}: the finger the box moves
    with (its y shifts by side × width/2; 0 for the palm); ``cover`` metres:
    the farthest any point of the box's surface lies from a sample (half the
    grid cell's diagonal).
    """

    points: np.ndarray
    side: float
    cover: float

    def distances(self, T: np.ndarray, width: np.ndarray, sdf: SignedDistanceField) -> np.ndarray:
        """Signed distances (N, P), metres, of the samples placed at grasps T (N, 4, 4) of contact distance width (N,) metres."""
        R, t = T[:, :3, :3], T[:, :3, 3]
        # R (p + side·w/2·e_y) + t = R p + (side·w/2·R e_y + t)
        world = self.points[None] @ np.swapaxes(R, 1, 2)
        world += (self.side * width[:, None] / 2 * R[:, :, 1] + t)[:, None]
        return sdf.distance(world.reshape(-1, 3)).reshape(len(T), -1)


def _box_samples(settings: GraspSettings, coarsening: float = 1.0) -> list[_BoxSamples]:
    boxes = hand_boxes(0.0, settings)
    spacing = np.array([settings.palm_spacing, settings.finger_spacing, settings.finger_spacing]) * coarsening
    return [_BoxSamples(box_surface_grid(lo, hi, h), side, h / np.sqrt(2)) for (lo, hi), h, side in zip(boxes, spacing, (0.0, 1.0, -1.0))]


def _any_inside(points: np.ndarray, lo: np.ndarray, hi: np.ndarray) -> np.ndarray:
    """(N,) whether any of points (N, V, 3) lies in the box [lo, hi] (3,)."""
    return ((points >= lo) & (points <= hi)).all(axis=2).any(axis=1)


def hand_is_free(T_obj_grasp: np.ndarray, width: np.ndarray, model: ObjectModel, sdf: SignedDistanceField, settings: GraspSettings) -> np.ndarray:
    """Which grasps leave the hand model (:func:`hand_boxes`) free of the object.

    A box is free when every point of its surface lies farther than
    ``settings.sdf_error`` from the object by the field, and no vertex of the
    mesh lies inside it. Each box is tested coarse to fine: on a grid
    ``coarse_factor`` times coarser, a sample inside the object rejects the
    grasp and samples all farther than their cover accept the box; the rest
    are decided on the fine grid.

    Args:
        T_obj_grasp: (N, 4, 4) grasp poses in the object frame, metres.
        width: (N,) contact distances, metres.
        model: the object; its vertices rule out an object held whole inside a box.
        sdf: the object's signed distance field.

    Returns:
        (N,) bool.
    """
    T = np.asarray(T_obj_grasp, dtype=np.float64).reshape(-1, 4, 4)
    width = np.asarray(width, dtype=np.float64).reshape(-1)
    free = np.ones(len(T), dtype=bool)
    margin = settings.sdf_error
    for coarse, fine in zip(_box_samples(settings, settings.coarse_factor), _box_samples(settings)):
        for start in range(0, len(T), settings.batch):
            index = np.arange(start, min(start + settings.batch, len(T)))
            index = index[free[index]]
            if len(index) == 0:
                continue
            d = coarse.distances(T[index], width[index], sdf)
            free[index[(d < 0).any(axis=1)]] = False
            unsure = index[(d >= 0).all(axis=1) & ~(d > coarse.cover + margin).all(axis=1)]
            if len(unsure):
                free[unsure] = (fine.distances(T[unsure], width[unsure], sdf) > fine.cover + margin).all(axis=1)
    vertices = model.vertices.astype(np.float64)
    chosen = np.flatnonzero(free)
    for start in range(0, len(chosen), settings.batch):
        index = chosen[start : start + settings.batch]
        R, t = T[index, :3, :3], T[index, :3, 3]
        local = (vertices[None] - t[:, None]) @ R  # (n, V, 3) in each grasp frame: Rᵀ (v − t)
        inside = _any_inside(local, *settings.hand.palm_box)
        local[..., 1] = np.abs(local[..., 1]) - width[index, None] / 2  # both fingers onto the +y one of width 0
        inside |= _any_inside(local, *hand_boxes(0.0, settings)[1])
        free[index[inside]] = False
    return free


def tips_past_object(T_obj_grasp: np.ndarray, model: ObjectModel, hand: PandaHand) -> np.ndarray:
    """Whether the fingertips reach past the object's far side along the approach (into what it stands on).

    Args:
        T_obj_grasp: (N, 4, 4) grasp poses in the object frame, metres.

    Returns:
        (N,) bool: the tips lie beyond every vertex along the grasp's z axis.
    """
    T = np.asarray(T_obj_grasp, dtype=np.float64).reshape(-1, 4, 4)
    z, origin = T[:, :3, 2], T[:, :3, 3]
    reach = np.einsum("vj,nj->nv", model.vertices.astype(np.float64), z).max(axis=1) - np.einsum("nj,nj->n", origin, z)
    return hand.finger_z[1] > reach


# -- ranking and thinning ----------------------------------------------------------------------


def grasp_distance(T_a: np.ndarray, T_b: np.ndarray, rotation_weight: float) -> np.ndarray:
    """Distance between grasp poses (…, 4, 4): metres of translation plus ``rotation_weight`` (m/rad) × rotation angle.

    The angle is the smaller of the two to ``T_b`` and to ``T_b`` turned half
    about its z axis, since the hand is symmetric under that turn.
    """
    flip = rot_z(np.pi)
    Ra, Rb = T_a[..., :3, :3], T_b[..., :3, :3]
    angle = np.minimum(rotation_angle(Ra, Rb), rotation_angle(Ra, Rb @ flip))
    return np.linalg.norm(T_a[..., :3, 3] - T_b[..., :3, 3], axis=-1) + rotation_weight * angle


def farthest_point_thinning(T: np.ndarray, count: int, rotation_weight: float) -> np.ndarray:
    """Indices of ``count`` poses among T (N, 4, 4), each chosen farthest from those before it, starting at index 0."""
    n = len(T)
    if n <= count:
        return np.arange(n)
    chosen = [0]
    nearest = grasp_distance(T, T[0][None], rotation_weight)
    for _ in range(count - 1):
        i = int(np.argmax(nearest))
        chosen.append(i)
        nearest = np.minimum(nearest, grasp_distance(T, T[i][None], rotation_weight))
    return np.asarray(chosen)


def sample_grasps(
    model: ObjectModel,
    count: int = 100,
    settings: GraspSettings = GraspSettings(),
    seed: int = 0,
    sdf: SignedDistanceField | None = None,
) -> list[Grasp]:
    """Up to ``count`` diverse antipodal grasps of ``model`` whose hand model is free of it, best first.

    Args:
        model: the object (vertices in metres).
        count: most grasps returned; fewer where the object offers fewer (none
            where it is too wide for the hand everywhere).
        settings: sampling, hand and ranking settings.
        seed: seed of the surface samples and approach phases.
        sdf: the object's signed distance field (built here, spacing
            ``settings.sdf_voxel``, when not given).

    Returns:
        Grasps sorted by quality (tips inside the object's extent first).
    """
    if count <= 0:
        return []
    rng = np.random.default_rng(seed)
    first, second, quality = antipodal_pairs(model, settings.contact_samples, settings, rng)
    if len(first) == 0:
        return []
    if sdf is None:
        sdf = build_sdf(model, voxel=settings.sdf_voxel)
    T = grasp_frames(first, second, settings.approaches, rng).reshape(-1, 4, 4)
    width = np.repeat(np.linalg.norm(second - first, axis=1), settings.approaches)
    quality = np.repeat(quality, settings.approaches)
    free = hand_is_free(T, width, model, sdf, settings)
    T, width, quality = T[free], width[free], quality[free]
    if len(T) == 0:
        return []
    past = tips_past_object(T, model, settings.hand)
    order = np.lexsort((-quality, past))[: settings.pool_factor * count]
    keep = order[farthest_point_thinning(T[order], count, settings.rotation_weight)]
    keep = keep[np.lexsort((-quality[keep], past[keep]))]
    return [Grasp(T[i], float(width[i]), float(quality[i])) for i in keep]


# -- cache -------------------------------------------------------------------------------------


def grasps_path(cache_dir, model: ObjectModel, count: int, settings: GraspSettings = GraspSettings()) -> Path:
    """``<cache>/grasps/<name>-<short hash>-<settings key>-n<count>.npz``."""
    return resolve_cache_dir(cache_dir) / "grasps" / f"{model.name}-{model.short_hash}-{settings.key()}-n{count}.npz"


def save_grasps(path: Path, grasps: Sequence[Grasp], model_hash: str, settings_key: str) -> None:
    """Write ``grasps`` to ``path`` (.npz of plain arrays) atomically."""
    buf = io.BytesIO()
    np.savez(
        buf,
        T_obj_grasp=grasp_poses(grasps),
        width=np.array([g.width for g in grasps], dtype=np.float64),
        quality=np.array([g.quality for g in grasps], dtype=np.float64),
        model_hash=model_hash,
        settings_key=settings_key,
    )
    atomic_write_bytes(Path(path), buf.getvalue())


def load_grasps(path: Path) -> tuple[list[Grasp], str, str]:
    """Read a file written by :func:`save_grasps` (no pickle): the grasps, the model hash and the settings key."""
    with np.load(path, allow_pickle=False) as z:
        T, width, quality = z["T_obj_grasp"].reshape(-1, 4, 4), z["width"], z["quality"]
        grasps = [Grasp(T[i].copy(), float(width[i]), float(quality[i])) for i in range(len(T))]
        return grasps, str(z["model_hash"]), str(z["settings_key"])


def object_grasps(model: ObjectModel, count: int = 100, cache_dir=None, settings: GraspSettings = GraspSettings()) -> list[Grasp]:
    """The model's grasps (:func:`sample_grasps`, seed 0) from the cache, computed and stored first if missing.

    Keyed by the model's content hash, ``count`` and the settings
    (:func:`grasps_path`); a file that does not load or belongs to another model
    is recomputed and replaced. The signed distance field comes from (and goes
    to) the same cache.
    """
    path = grasps_path(cache_dir, model, count, settings)
    if path.exists():
        try:
            grasps, model_hash, key = load_grasps(path)
            if model_hash == model.content_hash and key == settings.key():
                return grasps
        except (OSError, ValueError, KeyError, EOFError, zipfile.BadZipFile):
            pass  # damaged: recompute
    sdf = cached_sdf(model, cache_dir, voxel=settings.sdf_voxel, padding=DEFAULT_PADDING)
    grasps = sample_grasps(model, count, settings, seed=0, sdf=sdf)
    save_grasps(path, grasps, model.content_hash, settings.key())
    return grasps


# -- using grasps ------------------------------------------------------------------------------


def grasp_poses(grasps: Sequence[Grasp]) -> np.ndarray:
    """(N, 4, 4) the grasps' T_obj_grasp, metres."""
    if len(grasps) == 0:
        return np.zeros((0, 4, 4))
    return np.stack([np.asarray(g.T_obj_grasp, dtype=np.float64) for g in grasps])


def grasps_in_base(grasps: Sequence[Grasp], T_base_obj: np.ndarray) -> np.ndarray:
    """Grasp poses T_base_grasp (N, 4, 4), metres, for an (estimated) object pose T_base_obj (4, 4)."""
    return np.asarray(T_base_obj, dtype=np.float64) @ grasp_poses(grasps)


def gripper_segments(grasps: Sequence[Grasp], settings: GraspSettings = GraspSettings()) -> np.ndarray:
    """Line segments (N, 4, 2, 3) of a gripper glyph per grasp in the object frame, metres (as in the paper's Fig. 7).

    Per grasp: the two fingers, opened ``settings.opening_clearance`` beyond the contacts
    (from the palm's top to the tips), the bar across the palm's top joining
    them, and a stem back along the approach to the hand frame's origin.
    """
    hand = settings.hand
    T = grasp_poses(grasps)
    top = hand.palm_z[1] - hand.grasp_target_z
    tip = hand.finger_z[1]
    stem = -hand.grasp_target_z
    out = np.zeros((len(T), 4, 2, 3))
    for i, g in enumerate(grasps):
        y = g.width / 2 + settings.opening_clearance
        local = np.array(
            [
                [[0, -y, top], [0, -y, tip]],
                [[0, y, top], [0, y, tip]],
                [[0, -y, top], [0, y, top]],
                [[0, 0, top], [0, 0, stem]],
            ],
            dtype=np.float64,
        )
        out[i] = transform_points(T[i], local.reshape(-1, 3)).reshape(4, 2, 3)
    return out
