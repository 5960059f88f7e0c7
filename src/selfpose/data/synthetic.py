"""Synthetic training scenes: catalog objects on a randomized table, rendered by the system's renderer.

This is all the system can learn from at the start, when it knows only the
object models (paper III-B). Domain randomization covers what the real (here:
simulated) world will vary: table and background textures, lights (count,
colour, intensity, position), object poses (resting on the table, or free in
the air), distractor shapes and occluders, camera viewpoint, colour jitter,
blur, image noise and depth noise.

Scene ``i`` of a generator with seed ``s`` is a pure function of ``(s, i)`` and
the models: the same on every run, whatever was generated before it.
"""

from __future__ import annotations

from collections.abc import Iterator, Sequence
from dataclasses import dataclass, field

import cv2
import numpy as np

from selfpose.data.backgrounds import random_texture
from selfpose.geometry import intrinsics, invert, look_at, make_transform
from selfpose.objects.model import Material, ObjectModel
from selfpose.render.lights import Light, Lighting
from selfpose.rotations import axis_angle, quaternion_to_matrix


def d415_intrinsics(width: int, height: int) -> np.ndarray:
    """K (3, 3) of a RealSense D415-like colour camera (≈ 69° horizontal FOV at 640×480), scaled to (width, height)."""
    s = width / 640.0
    return intrinsics(615.0 * s, 615.0 * (height / 480.0), (width - 1) / 2.0, (height - 1) / 2.0)


@dataclass(frozen=True)
class SyntheticConfig:
    """Settings of the synthetic scene generator (defaults: the quick profile's)."""

    width: int = 160
    height: int = 120
    objects_per_scene: tuple[int, int] = (1, 5)
    distractors_per_scene: tuple[int, int] = (0, 3)
    free_object_prob: float = 0.15  # share of objects floating in a random orientation
    natural_rest_prob: float = 0.6  # share of resting objects standing on their natural base
    camera_distance: tuple[float, float] = (0.35, 0.75)  # metres from the look-at point (the robot looks from about 0.5 m)
    camera_elevation_deg: tuple[float, float] = (30.0, 88.0)
    camera_roll_deg: float = 10.0  # std of the roll about the optical axis
    scatter_radius: float = 0.2  # metres: objects within this disk on the table
    lights: tuple[int, int] = (1, 3)
    ambient: tuple[float, float] = (0.15, 0.55)
    light_intensity: tuple[float, float] = (0.3, 1.0)
    occluder_prob: float = 0.2  # chance of a floating occluder between camera and objects
    blur_prob: float = 0.3
    noise_std: tuple[float, float] = (0.0, 6.0)  # grey levels
    depth_noise: float = 0.002  # metres at 1 m, grows with z²
    depth_dropout: tuple[float, float] = (0.0, 0.04)
    pool_size: int = 24  # distinct table textures and distractors (bounded GPU uploads)


@dataclass(frozen=True)
class SceneObject:
    """One catalog object in a synthetic scene (ground truth of the synthetic data)."""

    name: str
    label: int  # 1-based class index
    T_cam_obj: np.ndarray  # (4, 4) metres
    center: tuple[float, float]  # projection of the object origin, pixels
    visible_fraction: float  # visible pixels / pixels of the unoccluded silhouette (also outside the image)
    pixels: int  # visible pixels


@dataclass
class SceneSample:
    """One synthetic RGB-D image with its labels.

    rgb (H, W, 3) uint8; depth (H, W) float32 metres (0 invalid); labels (H, W) int64 class per
    pixel (0 background); instances (H, W) int64 (0 none, i + 1 for ``objects[i]``); K (3, 3).
    """

    rgb: np.ndarray
    depth: np.ndarray
    labels: np.ndarray
    instances: np.ndarray
    K: np.ndarray
    objects: list[SceneObject] = field(default_factory=list)


# -- simple textured meshes for the table and distractors ----------------------------------------


def _planar_uv(vertices: np.ndarray, normals: np.ndarray) -> np.ndarray:
    """Box-projected texture coordinates (V, 2), repeating every 10 cm."""
    axis = np.argmax(np.abs(normals), axis=1)
    uv = np.empty((len(vertices), 2))
    for a in range(3):
        m = axis == a
        others = [i for i in range(3) if i != a]
        uv[m] = vertices[m][:, others] / 0.1
    return np.mod(uv, 1.0)


def textured_model(name: str, mesh, texture: np.ndarray, specular: float = 0.1) -> ObjectModel:
    """An ObjectModel of a trimesh with box-projected UVs and ``texture`` (H, W, 3) uint8."""
    v = np.asarray(mesh.vertices, dtype=np.float64)
    n = np.asarray(mesh.vertex_normals, dtype=np.float64)
    mat = Material(texture=texture, specular=specular)
    return ObjectModel(name=name, vertices=v, faces=np.asarray(mesh.faces), normals=n, uv=_planar_uv(v, n), catalog=mat, physical=mat)


def table_model(name: str, texture: np.ndarray, side: float = 2.0) -> ObjectModel:
    """A square plane of ``side`` metres at z = 0 facing +z; the texture is tiled 8 × 8 across it."""
    h = side / 2
    v = np.array([[-h, -h, 0], [h, -h, 0], [h, h, 0], [-h, h, 0]], dtype=np.float64)
    uv = (v[:, :2] + h) / side
    mat = Material(texture=cv2.resize(np.tile(texture, (8, 8, 1)), (1024, 1024), interpolation=cv2.INTER_AREA), specular=0.05)
    return ObjectModel(
        name=name,
        vertices=v,
        faces=np.array([[0, 1, 2], [0, 2, 3]]),
        normals=np.tile([0.0, 0.0, 1.0], (4, 1)),
        uv=uv,
        catalog=mat,
        physical=mat,
    )


def _distractor(rng: np.random.Generator, index: int) -> ObjectModel:
    import trimesh

    kind = rng.choice(["box", "cylinder", "sphere", "capsule"])
    s = rng.uniform(0.03, 0.12, 3)
    if kind == "box":
        mesh = trimesh.creation.box(extents=s)
    elif kind == "cylinder":
        mesh = trimesh.creation.cylinder(radius=s[0] / 2, height=s[2], sections=24)
    elif kind == "sphere":
        mesh = trimesh.creation.icosphere(subdivisions=2, radius=s[0] / 2)
    else:
        mesh = trimesh.creation.capsule(height=s[2], radius=s[0] / 3, count=[12, 12])
    return textured_model(f"distractor-{index}", mesh, random_texture(rng, 128), specular=float(rng.uniform(0, 0.5)))


# -- poses ---------------------------------------------------------------------------------------

_FACE_DOWN = [
    np.eye(3),
    axis_angle([1, 0, 0], np.pi),
    axis_angle([1, 0, 0], np.pi / 2),
    axis_angle([1, 0, 0], -np.pi / 2),
    axis_angle([0, 1, 0], np.pi / 2),
    axis_angle([0, 1, 0], -np.pi / 2),
]


def random_rotation(rng: np.random.Generator) -> np.ndarray:
    """A uniformly random rotation (3, 3): a normalised 4-d normal draw as a quaternion.

    Its draws (four normals, read as w, x, y, z) are kept as they were, so that a
    generator state gives the rotations that cached data and trained networks saw;
    :func:`selfpose.rotations.random_rotations` draws differently.
    """
    w, x, y, z = rng.normal(size=4)
    return quaternion_to_matrix([x, y, z, w])


class SyntheticScenes:
    """Deterministic stream of synthetic scenes of ``models`` (class i + 1 is ``models[i]``).

    Args:
        models: the catalog objects to learn (their *catalog* look is rendered).
        config: generator settings.
        seed: scene ``i`` depends only on ``(seed, i)``.
        renderer: a :class:`~selfpose.render.Renderer` to share; one is made if None.
    """

    def __init__(self, models: Sequence[ObjectModel], config: SyntheticConfig = SyntheticConfig(), seed: int = 0, renderer=None):
        from selfpose.render.renderer import Renderer

        if not models:
            raise ValueError("SyntheticScenes needs at least one object model")
        self.models = list(models)
        self.classes = [m.name for m in self.models]
        self.config = config
        self.seed = int(seed)
        self.renderer = renderer or Renderer()
        self.K = d415_intrinsics(config.width, config.height)
        pool = np.random.default_rng([self.seed, 7_000_001])
        self._tables = [table_model(f"table-{i}", random_texture(pool, 128)) for i in range(config.pool_size)]
        self._distractors = [_distractor(pool, i) for i in range(config.pool_size)]

    def __getitem__(self, index: int) -> SceneSample:
        return self.sample(index)

    def __iter__(self) -> Iterator[SceneSample]:
        i = 0
        while True:
            yield self.sample(i)
            i += 1

    # -- one scene -------------------------------------------------------------------------------
    def sample(self, index: int, visibility: bool = True) -> SceneSample:
        """Scene ``index``. ``visibility=False`` skips the per-object silhouette renders behind
        ``SceneObject.visible_fraction`` (left NaN), which training does not need."""
        cfg = self.config
        rng = np.random.default_rng([self.seed, int(index)])
        k = int(rng.integers(cfg.objects_per_scene[0], min(cfg.objects_per_scene[1], len(self.models)) + 1))
        chosen = rng.choice(len(self.models), size=k, replace=False)
        placed = self._place(rng, [self.models[c] for c in chosen])
        distractors = [self._distractors[int(j)] for j in rng.integers(0, len(self._distractors), rng.integers(cfg.distractors_per_scene[0], cfg.distractors_per_scene[1] + 1))]
        placed_d = self._place(rng, distractors, occupied=[(p[1][:2, 3], p[2]) for p in placed], free_prob=0.1)

        centre = np.mean([T[:3, 3] for _, T, _ in placed], axis=0) if placed else np.zeros(3)
        target = centre + np.array([*rng.normal(0, 0.03, 2), 0.0])
        el = np.radians(rng.uniform(*cfg.camera_elevation_deg))
        az = rng.uniform(0, 2 * np.pi)
        dist = rng.uniform(*cfg.camera_distance)
        eye = target + dist * np.array([np.cos(el) * np.cos(az), np.cos(el) * np.sin(az), np.sin(el)])
        T_world_cam = look_at(eye, target, up=(0.0, 0.0, 1.0)) @ make_transform(axis_angle([0, 0, 1], np.radians(rng.normal(0, cfg.camera_roll_deg))), np.zeros(3))
        T_cam_world = invert(T_world_cam)

        items = [(m, T_cam_world @ T) for m, T, _ in placed]
        extra = [(m, T_cam_world @ T) for m, T, _ in placed_d]
        if rng.random() < cfg.occluder_prob and items:
            # A shape floating between the camera and one object, partly covering it.
            target_obj = items[int(rng.integers(len(items)))][1][:3, 3]
            frac = rng.uniform(0.3, 0.7)
            pos = target_obj * frac + rng.normal(0, 0.03, 3) * [1, 1, 0]
            occ = self._distractors[int(rng.integers(len(self._distractors)))]
            extra.append((occ, make_transform(random_rotation(rng), pos)))
        table = self._tables[int(rng.integers(len(self._tables)))]
        scene = items + extra + [(table, T_cam_world)]

        lighting = self._lighting(rng, T_cam_world)
        size = (cfg.width, cfg.height)
        out = self.renderer.render(self.K, size, scene, lighting, material="catalog")

        instances = np.where(out.mask <= len(items), out.mask, 0).astype(np.int64)
        labels = np.zeros_like(instances)
        objects = []
        for i, ((model, T_cam_obj), idx) in enumerate(zip(items, chosen)):
            inst = i + 1
            labels[instances == inst] = idx + 1
            visible = int((instances == inst).sum())
            if visibility:
                fraction = visible / self._silhouette_pixels(model, T_cam_obj) if visible else 0.0
            else:
                fraction = float("nan")
            t = T_cam_obj[:3, 3]
            uv = self.K @ t
            objects.append(
                SceneObject(
                    name=model.name,
                    label=int(idx + 1),
                    T_cam_obj=T_cam_obj,
                    center=(float(uv[0] / uv[2]), float(uv[1] / uv[2])),
                    visible_fraction=fraction,
                    pixels=visible,
                )
            )
        rgb = self._augment_rgb(rng, out.rgb)
        depth = self._augment_depth(rng, out.depth)
        return SceneSample(rgb=rgb, depth=depth, labels=labels, instances=instances, K=self.K.copy(), objects=objects)

    def _silhouette_pixels(self, model: ObjectModel, T_cam_obj: np.ndarray) -> int:
        """Pixels of the object's unoccluded silhouette, counting the part outside the image:
        rendered alone on a canvas twice the image's size, centred on it."""
        w, h = self.config.width, self.config.height
        K = self.K.copy()
        K[0, 2] += w / 2
        K[1, 2] += h / 2
        return max(1, int((self.renderer.render(K, (2 * w, 2 * h), [(model, T_cam_obj)], colour=False).mask > 0).sum()))

    def _place(self, rng, models, occupied=None, free_prob=None):
        """Poses T_world_obj on the table (z = 0 is its top), without overlaps between footprints."""
        cfg = self.config
        free_prob = cfg.free_object_prob if free_prob is None else free_prob
        occupied = list(occupied or [])
        out = []
        for model in models:
            free = rng.random() < free_prob
            if free:
                R = random_rotation(rng)
            else:
                base = _FACE_DOWN[0] if rng.random() < cfg.natural_rest_prob else _FACE_DOWN[int(rng.integers(1, 6))]
                R = axis_angle([0, 0, 1], rng.uniform(0, 2 * np.pi)) @ base
            v = model.vertices.astype(np.float64) @ R.T
            radius = float(np.linalg.norm(v[:, :2], axis=1).max())
            for _ in range(30):
                xy = rng.uniform(-cfg.scatter_radius, cfg.scatter_radius, 2)
                if all(np.linalg.norm(xy - c) > radius + r for c, r in occupied):
                    break
            else:
                continue  # no room left: leave this object out
            z = -float(v[:, 2].min()) + (rng.uniform(0.02, 0.2) if free else 0.0)
            occupied.append((xy, radius))
            out.append((model, make_transform(R, [xy[0], xy[1], z]), radius))
        return out

    def _lighting(self, rng, T_cam_world) -> Lighting:
        cfg = self.config
        lights = []
        for _ in range(int(rng.integers(cfg.lights[0], cfg.lights[1] + 1))):
            pos_world = np.array([*rng.uniform(-1.0, 1.0, 2), rng.uniform(0.4, 1.5)])
            pos_cam = T_cam_world[:3, :3] @ pos_world + T_cam_world[:3, 3]
            tint = np.clip(1.0 + rng.normal(0, 0.08, 3), 0.7, 1.3)
            lights.append(Light(position=tuple(pos_cam), color=tuple(tint), intensity=float(rng.uniform(*cfg.light_intensity))))
        return Lighting(lights=tuple(lights), ambient=float(rng.uniform(*cfg.ambient)))

    def _augment_rgb(self, rng, rgb: np.ndarray) -> np.ndarray:
        cfg = self.config
        img = rgb.astype(np.float32)
        hsv = cv2.cvtColor(rgb, cv2.COLOR_RGB2HSV).astype(np.float32)
        hsv[..., 0] = (hsv[..., 0] + rng.normal(0, 3)) % 180
        hsv[..., 1] *= rng.uniform(0.7, 1.3)
        img = cv2.cvtColor(np.clip(hsv, 0, 255).astype(np.uint8), cv2.COLOR_HSV2RGB).astype(np.float32)
        img = (img - 128) * rng.uniform(0.75, 1.25) + 128 + rng.normal(0, 12)  # contrast, brightness
        img *= np.clip(1 + rng.normal(0, 0.06, 3), 0.8, 1.2)  # white balance
        if rng.random() < cfg.blur_prob:
            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.4, 1.2))
        img += rng.normal(0, rng.uniform(*cfg.noise_std), img.shape)
        return np.clip(img, 0, 255).astype(np.uint8)

    def _augment_depth(self, rng, depth: np.ndarray) -> np.ndarray:
        cfg = self.config
        d = depth.astype(np.float32)
        valid = d > 0
        d = d + rng.normal(0, 1, d.shape).astype(np.float32) * cfg.depth_noise * d * d
        d = np.round(d * 1000) / 1000  # millimetre quantization
        drop = rng.random(d.shape) < rng.uniform(*cfg.depth_dropout)
        d[drop | ~valid] = 0
        return d
