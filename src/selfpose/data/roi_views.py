"""Training pairs for an object's auto-encoder: an augmented RoI and the clean rendering it must reconstruct.

Both are rendered on the optical axis at ``render_depth`` through the
:class:`~selfpose.perception.roi.RoiCamera` the codebook and the particle
filter use, so the clean target is exactly what
the codebook holds for that rotation. The input then gets what real RoIs have:
random lights, shifts and scale jitter (an imperfect particle), occlusion,
truncation by the image border, colour jitter, blur and noise.

Two kinds of input (``RoiAugmentation.masked``):

- *masked* (the default): the RoI as the pipeline cuts it, with every pixel
  outside the object's segmentation mask set to black
  (:func:`selfpose.perception.roi.crop_masked_roi`). The mask is imperfect: it
  is grown or shrunk by a few pixels (a grown mask lets some background in),
  occluders cut black holes into it, and the image border truncates it.
- *unmasked*: the object over a random textured background with textured occluders.

Masking is what makes the codes usable in clutter on a CPU budget: measured on
cracker_box RoIs cut from synthetic test scenes (2,000 steps), retrieval
within 15° went from 7% (unmasked training and input) to 35% (masked).

Shift and scale jitter are kept small (2% of the RoI side, std). PoseRBPF
scores each particle's translation by how well its RoI's code matches the
codebook, so codes should change when the RoI is misaligned rather than
ignore it; and invariance to large shifts is what the networks learned worst.
Measured after 1,000 steps, on augmented RoIs cut at the true centre: mug 20%
within 15° when trained with 8% jitter, 47% with 2% (cracker_box 81% with 2%).
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np

from selfpose.data.backgrounds import random_texture
from selfpose.data.synthetic import random_rotation
from selfpose.objects.model import ObjectModel
from selfpose.perception.roi import CLEAN_LIGHTING, RoiCamera
from selfpose.render.lights import Light, Lighting


@dataclass(frozen=True)
class RoiAugmentation:
    masked: bool = True  # inputs cut out by an (imperfect) object mask, black elsewhere
    shift: float = 0.02  # std of the RoI centre offset, share of the RoI side (small: see the module docstring)
    scale: float = 0.02  # std of the log scale jitter
    occlusion_prob: float = 0.5
    max_occlusion: float = 0.4  # share of the RoI side an occluder spans at most
    mask_noise_px: int = 2  # masked inputs: the mask grows or shrinks by up to this many pixels
    truncation_prob: float = 0.3  # share of inputs cut by an image border (black beyond it)
    max_truncation: float = 0.45  # share of the RoI side beyond the border, at most
    blur_prob: float = 0.3
    noise_std: float = 6.0  # grey levels, upper bound


class RoiViews:
    """Deterministic batches of (input, target, rotation) for one object.

    Batch ``b`` depends only on ``(seed, b)``. Images are (N, S, S, 3) uint8;
    rotations (N, 3, 3) are ``R_cam_obj`` of the on-axis views.

    With ``reuse_renders`` only the first half of a batch is rendered anew; the
    second half re-augments the renderings of batch ``b − 1``'s first half
    (new shifts, occluders, mask noise, colour jitter and noise; same rotations
    and lights). Rendering is up to half of a training step's cost on a CPU.
    """

    def __init__(
        self,
        model: ObjectModel,
        roi_size: int,
        render_depth: float,
        seed: int = 0,
        augmentation: RoiAugmentation = RoiAugmentation(),
        renderer=None,
        reuse_renders: bool = False,
    ):
        from selfpose.render.renderer import Renderer

        self.model = model
        self.size = int(roi_size)
        self.render_depth = float(render_depth)
        self.camera = RoiCamera.for_object(model.diameter, self.size, self.render_depth)
        self.side = self.camera.side_m
        self.K = self.camera.K
        self.seed = int(seed)
        self.aug = augmentation
        self.reuse_renders = bool(reuse_renders)
        self.renderer = renderer or Renderer()
        self._renders: dict[tuple[int, int], tuple] = {}
        pool = np.random.default_rng([self.seed, 9_000_001])
        self._textures = [random_texture(pool, 2 * self.size) for _ in range(32)]

    def poses(self, rotations: np.ndarray) -> np.ndarray:
        """T_cam_obj (N, 4, 4) on the optical axis at the render depth."""
        return self.camera.on_axis(rotations)

    def clean(self, rotations: np.ndarray) -> np.ndarray:
        """Clean target renderings (N, S, S, 3) uint8 on black."""
        return self.renderer.render_batch(self.model, self.K, self.size, self.poses(rotations), CLEAN_LIGHTING).rgb

    def batch(self, index: int, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        index = int(index)
        if not self.reuse_renders:
            rng = np.random.default_rng([self.seed, index])
            R, target, lit_rgb, lit_mask = self._render(rng, n)
            inputs = self._augment(rng, lit_rgb, lit_mask)
            return inputs, target, R
        fresh = (n + 1) // 2
        parts = [self._rendered(index, fresh)]
        if n > fresh:
            parts.append(tuple(a[: n - fresh] for a in self._rendered(index - 1 if index > 0 else index, fresh)))
        self._renders = {k: v for k, v in self._renders.items() if k[0] >= index - 1}
        rng = np.random.default_rng([self.seed, index, 1])
        R, target, lit_rgb, lit_mask = (np.concatenate(a) for a in zip(*parts))
        inputs = self._augment(rng, lit_rgb, lit_mask)
        return inputs, target, R

    def _rendered(self, index: int, n: int) -> tuple:
        key = (index, n)
        if key not in self._renders:
            self._renders[key] = self._render(np.random.default_rng([self.seed, index]), n)
        return self._renders[key]

    def _render(self, rng, n: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """n random rotations (n, 3, 3), their clean renderings, and renderings (rgb, mask) under random lights."""
        R = np.stack([random_rotation(rng) for _ in range(n)])
        # One pass for both lightings: the geometry is most of the cost on a CPU.
        out = self.renderer.render_batch(self.model, self.K, self.size, self.poses(R), self._random_lighting(rng), second_lighting=CLEAN_LIGHTING)
        return R, out.rgb2, out.rgb, out.mask

    def _random_lighting(self, rng) -> Lighting:
        lights = []
        for _ in range(int(rng.integers(1, 4))):
            pos = (rng.uniform(-1, 1), rng.uniform(-1, 0.5), rng.uniform(-0.2, 0.8))
            tint = tuple(np.clip(1 + rng.normal(0, 0.08, 3), 0.7, 1.3))
            lights.append(Light(position=pos, color=tint, intensity=float(rng.uniform(0.3, 1.0))))
        return Lighting(lights=tuple(lights), ambient=float(rng.uniform(0.15, 0.55)))

    def _augment(self, rng, rgb: np.ndarray, mask: np.ndarray) -> np.ndarray:
        """Augmented inputs (N, S, S, 3) uint8 from renderings rgb (N, S, S, 3) and their masks (N, S, S)."""
        s, a = self.size, self.aug
        n = len(rgb)
        imgs = np.empty((n, s, s, 3), np.float32)
        keep = np.ones((n, s, s), bool)
        for i in range(n):
            imgs[i], keep[i] = self._geometry(rng, rgb[i], mask[i])
        # Photometric jitter for the whole batch at once: contrast, brightness, white balance, noise.
        # (Blurring before it, as _geometry does, is the same as after: both are linear.)
        contrast = rng.uniform(0.8, 1.2, (n, 1, 1, 1)).astype(np.float32)
        brightness = rng.normal(0, 10, (n, 1, 1, 1)).astype(np.float32)
        balance = np.clip(1 + rng.normal(0, 0.06, (n, 1, 1, 3)), 0.8, 1.2).astype(np.float32)
        noise = rng.uniform(0, a.noise_std, (n, 1, 1, 1)).astype(np.float32)
        imgs -= 128
        imgs *= contrast
        imgs += 128 + brightness
        imgs *= balance
        grain = rng.standard_normal(imgs.shape, dtype=np.float32)
        grain *= noise
        imgs += grain
        imgs[~keep] = 0
        for i in np.flatnonzero(rng.random(n) < a.truncation_prob):
            self._truncate(rng, imgs[i])
        return np.clip(imgs, 0, 255).astype(np.uint8)

    def _geometry(self, rng, rgb: np.ndarray, mask: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """One input before photometric jitter (S, S, 3) float32, and the pixels it keeps (S, S) bool."""
        s, a = self.size, self.aug
        # An imperfect RoI: the object shifted and scaled about the centre (large shifts truncate it).
        c = (s - 1) / 2
        scale = float(np.exp(rng.normal(0, a.scale)))
        dx, dy = rng.normal(0, a.shift * s, 2)
        M = np.array([[scale, 0, c - scale * c + dx], [0, scale, c - scale * c + dy]])
        obj = cv2.warpAffine(rgb, M, (s, s), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0)
        inside = cv2.warpAffine(mask, M, (s, s), flags=cv2.INTER_NEAREST, borderMode=cv2.BORDER_CONSTANT, borderValue=0) > 0
        keep = self._noisy_mask(rng, inside) if a.masked else np.ones((s, s), bool)
        img = np.where(inside[..., None], obj, self._texture_patch(rng))
        if rng.random() < a.occlusion_prob:
            occluder = self._occluder(rng)
            if a.masked:
                keep &= ~occluder
            else:
                img = np.where(occluder[..., None], self._texture_patch(rng), img)
        img = img.astype(np.float32)
        if rng.random() < a.blur_prob:
            img = cv2.GaussianBlur(img, (0, 0), rng.uniform(0.3, 1.0))
        return img, keep

    def _texture_patch(self, rng) -> np.ndarray:
        s = self.size
        tex = self._textures[int(rng.integers(len(self._textures)))]
        ox, oy = rng.integers(0, tex.shape[0] - s, 2)
        return tex[oy : oy + s, ox : ox + s]

    def _noisy_mask(self, rng, inside: np.ndarray) -> np.ndarray:
        """The object's mask grown (letting background in) or shrunk by a few pixels."""
        k = int(rng.integers(-self.aug.mask_noise_px, self.aug.mask_noise_px + 1))
        if k == 0:
            return inside.copy()
        kernel = np.ones((2 * abs(k) + 1, 2 * abs(k) + 1), np.uint8)
        op = cv2.dilate if k > 0 else cv2.erode
        return op(inside.astype(np.uint8), kernel) > 0

    def _occluder(self, rng) -> np.ndarray:
        """(S, S) bool: a random polygon covering part of the RoI."""
        s = self.size
        span = rng.uniform(0.15, self.aug.max_occlusion) * s
        cx, cy = rng.uniform(0, s, 2)
        n = int(rng.integers(3, 7))
        ang = np.sort(rng.uniform(0, 2 * np.pi, n))
        r = rng.uniform(0.4, 1.0, n) * span
        poly = np.stack([cx + r * np.cos(ang), cy + r * np.sin(ang)], 1).astype(np.int32)
        layer = np.zeros((s, s), np.uint8)
        cv2.fillPoly(layer, [poly], 1)
        return layer > 0

    def _truncate(self, rng, img: np.ndarray) -> None:
        """Black out everything beyond an image border crossing the RoI (in place)."""
        cut = max(1, int(rng.uniform(0.05, self.aug.max_truncation) * self.size))
        side = int(rng.integers(4))
        if side == 0:
            img[:cut] = 0
        elif side == 1:
            img[-cut:] = 0
        elif side == 2:
            img[:, :cut] = 0
        else:
            img[:, -cut:] = 0
