"""Shifting rotation distributions with the camera's rotation (paper III-C)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from selfpose.estimation.grid_shift import shift_rotations
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.rotations import axis_angle, random_rotations, rotation_angle


def peaked(grid: RotationGrid, R: np.ndarray) -> torch.Tensor:
    d = torch.zeros(1, grid.size)
    d[0, int(grid.nearest(R))] = 1.0
    return d


@pytest.mark.parametrize("seed", range(6))
def test_shifted_mode_follows_the_rotation(seed):
    grid = RotationGrid(10.0)
    rng = np.random.default_rng(seed)
    R = random_rotations(rng, 1)[0]
    start = grid.rotations(grid.nearest(R))
    delta = axis_angle(rng.normal(size=3), rng.uniform(0.1, 0.6))
    out = shift_rotations(peaked(grid, start), grid, delta)
    mode = grid.rotations(int(out.argmax()))
    # one grid cell: half a step on each of the three axes, at most
    assert rotation_angle(mode, delta @ start) < np.sqrt(3) * grid.step
    assert out.sum().item() == pytest.approx(1.0, abs=1e-5)


def test_shift_and_back_returns_the_distribution_up_to_blur():
    grid = RotationGrid(10.0)
    rng = np.random.default_rng(3)
    centre = grid.rotations(grid.nearest(random_rotations(rng, 1)[0]))
    # a smooth bump around one rotation
    angles = rotation_angle(grid.all_rotations, centre[None])
    dist = torch.from_numpy(np.exp(-0.5 * (angles / 0.35) ** 2).astype(np.float32))[None]
    dist /= dist.sum()
    delta = axis_angle(np.array([0.2, -0.7, 0.4]), 0.4)
    back = shift_rotations(shift_rotations(dist, grid, delta), grid, delta.T)
    assert rotation_angle(grid.rotations(int(back.argmax())), centre) < np.sqrt(3) * grid.step
    # total variation distance small: interpolation blurs, it does not move mass away
    returned = 0.5 * (back - dist).abs().sum().item()
    moved = 0.5 * (shift_rotations(dist, grid, delta) - dist).abs().sum().item()
    assert returned < 0.15 and moved > 0.35 and returned < moved / 3


def test_azimuth_wraps_around():
    grid = RotationGrid(10.0)
    # a viewpoint at azimuth 355° (between the last bin and bin 0), turned about the object's z axis
    idx = np.ravel_multi_index((9, grid.shape[1] - 1, 0), grid.shape)
    R = grid.rotations(idx)
    delta = R @ axis_angle(np.array([0.0, 0.0, 1.0]), np.radians(-20.0)) @ R.T  # turns the view by +20° azimuth
    out = shift_rotations(peaked(grid, R), grid, delta)
    i, j, k = np.unravel_index(int(out.argmax()), grid.shape)
    assert i == 9 and j in (1, 2)  # 350° + 20° wraps to 10° (bin 1), within one cell
