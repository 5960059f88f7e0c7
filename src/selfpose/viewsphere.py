"""Cameras on a sphere around a point: look-at poses by elevation and azimuth.

The geometry below the collection's way points, the world's camera tours and
the catalog's contact sheets, so none of them imports another: pure math,
metres and radians, poses ``T_world_cam`` of an OpenCV camera (:mod:`selfpose.geometry`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from selfpose.geometry import look_at


def sphere_direction(elevation: float, azimuth: float) -> np.ndarray:
    """(3,) unit vector from the centre to an eye at ``elevation`` above the horizontal plane and ``azimuth`` about +z from +x (radians)."""
    return np.array([np.cos(elevation) * np.cos(azimuth), np.cos(elevation) * np.sin(azimuth), np.sin(elevation)])


@dataclass(frozen=True)
class LookAt:
    """A camera way point: the camera at ``eye`` (3,) looking at ``target`` (3,), base frame, metres.

    ``up`` (3,) is the base direction that appears upwards in the image.
    """

    eye: np.ndarray
    target: np.ndarray
    up: np.ndarray
    azimuth: float
    elevation: float

    @property
    def pose(self) -> np.ndarray:
        """``T_base_cam`` (4, 4) of the OpenCV camera at this way point."""
        return look_at(self.eye, self.target, self.up)


def ring_waypoints(centre: Sequence[float], elevation: float, distance: float, count: int,
                   azimuth_range: tuple[float, float] = (0.0, 2 * np.pi),
                   up: Sequence[float] = (0.0, 0.0, 1.0)) -> list[LookAt]:
    """``count`` look-at way points on a ring around ``centre`` (3,), base frame.

    Args:
        centre: the point every view looks at, metres.
        elevation: angle of the eye above the horizontal plane through ``centre``, radians
            (π/2 looks straight down).
        distance: eye-to-centre distance, metres.
        count: number of way points (≥ 1).
        azimuth_range: (start, end) azimuths in radians, measured about base z from +x,
            of the direction centre → eye. A full turn (end − start = 2π) spaces the
            points evenly without repeating the start; a shorter arc includes both ends.
        up: base direction that should appear upwards in every image.

    Returns:
        Way points ordered by azimuth from ``start`` to ``end``.
    """
    if count < 1:
        raise ValueError(f"a ring needs at least one way point, got {count}")
    if distance <= 0:
        raise ValueError(f"distance must be positive, got {distance}")
    if not -np.pi / 2 < elevation <= np.pi / 2:
        raise ValueError(f"elevation must be in (-pi/2, pi/2], got {elevation}")
    centre = np.asarray(centre, dtype=np.float64)
    start, end = (float(a) for a in azimuth_range)
    full = np.isclose(abs(end - start), 2 * np.pi)
    if count == 1:
        az = np.array([start if full else 0.5 * (start + end)])
    else:
        az = np.linspace(start, end, count, endpoint=not full)
    up = np.asarray(up, dtype=np.float64)
    out = []
    for a in az:
        direction = sphere_direction(elevation, a)
        # straight down the up vector: pick the image's up from the azimuth instead
        view_up = up if abs(np.dot(direction, up)) < 1 - 1e-6 else -np.array([np.cos(a), np.sin(a), 0.0])
        out.append(LookAt(eye=centre + distance * direction, target=centre.copy(), up=view_up,
                          azimuth=float(a), elevation=float(elevation)))
    return out
