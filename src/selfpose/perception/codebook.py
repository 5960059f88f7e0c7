"""Codebooks: auto-encoder codes of an object rendered over the whole rotation grid.

Entry ``g`` of a codebook is the code of the clean rendering at rotation
``grid.rotations(g)`` (on the optical axis, at the auto-encoder's render depth),
so cosine similarities between an observed RoI's code and the codebook give a
score for every rotation of the grid at once: a rotation distribution is an
array of shape ``grid.shape``.

Only the viewpoints (elevation × azimuth) are rendered; the in-plane entries
are the same image rotated about the RoI centre, which is exact for an object
on the optical axis. Codebooks are cached under
``<cache>/codebooks/<model hash>-<weights hash>-<grid>.npz``.
"""

from __future__ import annotations

import hashlib
import io
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import torch

from selfpose.cache import atomic_write_bytes, resolve_cache_dir
from selfpose.objects.model import ObjectModel
from selfpose.perception.autoencoder import Autoencoder
from selfpose.perception.roi import CLEAN_LIGHTING, RoiCamera, roi_tensor
from selfpose.perception.rotation_grid import RotationGrid


@dataclass
class Codebook:
    """Codes (grid.size, D) float32, unit length, in the grid's flat order."""

    grid: RotationGrid
    codes: np.ndarray
    model_hash: str
    weights_hash: str
    render_depth: float

    def similarity(self, codes: np.ndarray) -> np.ndarray:
        """Cosine similarity (N, grid.size) of unit codes (N, D) with every entry."""
        return np.asarray(codes, dtype=np.float32) @ self.codes.T

    def best(self, codes: np.ndarray) -> np.ndarray:
        """Flat grid index (N,) of the most similar entry for each code."""
        return np.argmax(self.similarity(codes), axis=1)


def weights_hash(net: torch.nn.Module) -> str:
    """SHA-256 (hex) of a network's parameters and buffers, in state_dict order."""
    h = hashlib.sha256()
    for name, tensor in net.state_dict().items():
        h.update(name.encode())
        h.update(tensor.detach().cpu().contiguous().numpy().tobytes())
    return h.hexdigest()


def rotate_in_plane(images: np.ndarray, angle: float) -> np.ndarray:
    """Images (N, S, S, C) as seen after the camera turns by ``angle`` rad about its optical axis.

    Rz(ψ) maps camera (x right, y down) by (x, y) → (x cos ψ − y sin ψ, x sin ψ + y cos ψ),
    which on screen is a clockwise turn by ψ: OpenCV's positive angle is counter-clockwise.
    """
    s = images.shape[1]
    c = (s - 1) / 2.0
    M = cv2.getRotationMatrix2D((c, c), -np.degrees(angle), 1.0)
    return np.stack([cv2.warpAffine(im, M, (s, s), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_CONSTANT, borderValue=0) for im in images])


# Up to this many RoIs (the gate's two) are encoded from a plain (N, C, H, W) tensor: its convolutions take 30% less
# time there than from the channels-last view of the uint8 RoIs, which is the faster one from 32 RoIs on (a codebook's).
SMALL_BATCH = 8


def encode_tensor(net: Autoencoder, x: torch.Tensor) -> torch.Tensor:
    """``net.encode(x)`` for RoIs ``x`` (N, 3, S, S), up to :data:`SMALL_BATCH` of them from a plain tensor (see there)."""
    return net.encode(x.contiguous() if len(x) <= SMALL_BATCH else x)


@torch.inference_mode()
def encode_images(net: Autoencoder, images: np.ndarray, batch_size: int = 512) -> np.ndarray:
    """Codes (N, D) float32 of uint8 images (N, S, S, 3)."""
    net.eval()
    out = []
    for i in range(0, len(images), batch_size):
        x = roi_tensor(images[i : i + batch_size])
        out.append(encode_tensor(net, x).numpy())
    return np.concatenate(out) if out else np.zeros((0, net.cfg.code_dim), np.float32)


def build_codebook(
    model: ObjectModel,
    net: Autoencoder,
    grid: RotationGrid,
    render_depth: float,
    renderer=None,
    batch_size: int = 512,
    progress: bool = False,
) -> Codebook:
    """Render every viewpoint of ``grid``, rotate in-plane, encode: the object's codebook."""
    from tqdm import tqdm

    from selfpose.render.renderer import Renderer

    size = net.cfg.roi_size
    camera = RoiCamera.for_object(model.diameter, size, render_depth)
    poses = camera.on_axis(grid.view_rotations())
    own = renderer is None
    renderer = renderer or Renderer()
    try:
        images = renderer.render_batch(model, camera.K, size, poses, CLEAN_LIGHTING).rgb
    finally:
        if own:
            renderer.release()
    n_ip = grid.shape[2]
    codes = np.empty((grid.n_views, n_ip, net.cfg.code_dim), np.float32)
    for k in tqdm(range(n_ip), desc=f"codebook {model.name}", unit="in-plane", disable=not progress):
        rotated = images if k == 0 else rotate_in_plane(images, k * grid.step)
        codes[:, k] = encode_images(net, rotated, batch_size)
    return Codebook(grid=grid, codes=codes.reshape(grid.size, -1), model_hash=model.content_hash, weights_hash=weights_hash(net), render_depth=render_depth)


def codebook_path(cache_dir, model: ObjectModel, net: Autoencoder, grid: RotationGrid) -> Path:
    return resolve_cache_dir(cache_dir) / "codebooks" / f"{model.name}-{model.short_hash}-{weights_hash(net)[:12]}-{grid.step_deg:g}deg.npz"


def save_codebook(path: Path, book: Codebook) -> None:
    buf = io.BytesIO()
    np.savez(
        buf,
        codes=book.codes,
        step_deg=book.grid.step_deg,
        model_hash=book.model_hash,
        weights_hash=book.weights_hash,
        render_depth=book.render_depth,
    )
    atomic_write_bytes(Path(path), buf.getvalue())


def load_codebook(path: Path) -> Codebook:
    with np.load(path) as z:
        grid = RotationGrid(float(z["step_deg"]))
        codes = z["codes"]
        if codes.shape[0] != grid.size:
            raise ValueError(f"codebook {path} has {codes.shape[0]} entries, its grid {grid.size}")
        return Codebook(grid, codes, str(z["model_hash"]), str(z["weights_hash"]), float(z["render_depth"]))


def cached_codebook(model: ObjectModel, net: Autoencoder, grid: RotationGrid, render_depth: float, cache_dir=None, renderer=None, progress: bool = False) -> Codebook:
    """The codebook from the cache, built and stored first if missing (keyed by model, weights, grid)."""
    path = codebook_path(cache_dir, model, net, grid)
    if path.exists():
        try:
            return load_codebook(path)
        except (OSError, ValueError, KeyError):
            pass  # damaged: rebuild
    book = build_codebook(model, net, grid, render_depth, renderer=renderer, progress=progress)
    save_codebook(path, book)
    return book
