"""Moving rotation distributions with the camera: resampling a distribution on the rotation grid under a rotation ΔR.

When the camera turns by ΔR (``R_cam1_cam0``), an object rotation ``R`` seen
before is ``ΔR · R`` now. A distribution p over the grid (elevation × azimuth ×
in-plane, :mod:`selfpose.perception.rotation_grid`) therefore becomes

    p'(R_g) = p(ΔRᵀ · R_g)

for every grid rotation ``R_g``. ``ΔRᵀ · R_g`` falls between grid cells, so p is
read there by trilinear interpolation in (θ, φ, ψ) cell coordinates, azimuth and
in-plane wrapping around, elevation clamped at the poles (PoseRBPF resamples its
3-D grid the same way). The eight neighbours and weights of every cell depend
only on ΔR and the grid, so they are computed once per shift and applied to all
particles as one sparse product (G × G with 8 entries per row: about 9 ms for
100 particles on a 23,328-cell grid on this machine, against 150 ms for a dense
gather).

Interpolation blurs a little (a shift by half a cell spreads a peak over two
cells); :func:`shift_rotations` keeps each distribution normalised.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import scipy.sparse as sp
import torch

from selfpose.perception.rotation_grid import RotationGrid, decompose


@dataclass(frozen=True)
class GridShift:
    """Trilinear resampling of a rotation grid under one ΔR: ``source_to_target`` (G, G) sparse, 8 entries per target column."""

    source_to_target: sp.csr_matrix

    def apply(self, dist: torch.Tensor) -> torch.Tensor:
        """Shifted distributions (N, G) float32 of ``dist`` (N, G), each normalised to sum 1."""
        out = torch.from_numpy(np.ascontiguousarray(dist.numpy() @ self.source_to_target, dtype=np.float32))
        return out / out.sum(1, keepdim=True).clamp_min(1e-30)


def grid_shift(grid: RotationGrid, delta_R: np.ndarray) -> GridShift:
    """The resampling of ``grid`` that moves a distribution by ``delta_R`` (3, 3): p'(R_g) = p(ΔRᵀ R_g)."""
    delta_R = np.asarray(delta_R, dtype=np.float64)
    source = np.swapaxes(delta_R, -1, -2) @ grid.all_rotations  # (G, 3, 3): where each target cell's mass comes from
    el, az, ip = decompose(source)
    n_el, n_az, n_ip = grid.shape
    step = grid.step
    # continuous cell coordinates: elevation bins are centred ((i + ½)·step), the others start at 0
    ci = el / step - 0.5
    cj = az / step
    ck = ip / step
    i0 = np.floor(ci)
    j0 = np.floor(cj)
    k0 = np.floor(ck)
    fi, fj, fk = ci - i0, cj - j0, ck - k0
    corners_i = np.clip(np.stack([i0, i0 + 1], -1), 0, n_el - 1).astype(np.int64)  # (G, 2)
    corners_j = np.mod(np.stack([j0, j0 + 1], -1), n_az).astype(np.int64)
    corners_k = np.mod(np.stack([k0, k0 + 1], -1), n_ip).astype(np.int64)
    wi = np.stack([1 - fi, fi], -1)
    wj = np.stack([1 - fj, fj], -1)
    wk = np.stack([1 - fk, fk], -1)
    idx = np.ravel_multi_index((corners_i[:, :, None, None], corners_j[:, None, :, None], corners_k[:, None, None, :]), grid.shape)
    w = wi[:, :, None, None] * wj[:, None, :, None] * wk[:, None, None, :]
    g = grid.size
    targets = np.repeat(np.arange(g), 8)
    # entry (source, target): how much of the source cell's mass the target cell reads
    matrix = sp.csr_matrix((w.reshape(-1).astype(np.float32), (idx.reshape(-1), targets)), shape=(g, g))
    return GridShift(source_to_target=matrix)


def shift_rotations(dist: torch.Tensor, grid: RotationGrid, delta_R: np.ndarray) -> torch.Tensor:
    """Distributions (N, G) over ``grid`` moved by the rotation ``delta_R`` (3, 3) (see the module docstring)."""
    return grid_shift(grid, delta_R).apply(dist)
