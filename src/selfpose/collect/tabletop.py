"""What depth alone says is on the table: the pixels whose points stand above the table top near the workspace.

The robot knows its table (the plane z = 0 of the base frame), where the
workspace is, and where its camera is (forward kinematics), so it can find
what stands on the table without any network. With one object on the table
those pixels are the object's: the collection loop hands them to pose
initialization as a hint where the segmentation finds nothing (an object the
synthetic networks cannot see), and the gate lets that object's silhouette and
depth vouch for a pose where colour cannot judge (see
:func:`selfpose.estimation.evaluation.depth_vouch`).
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np

from selfpose.geometry import backproject, transform_points
from selfpose.interaction.push import workspace_mask


@dataclass(frozen=True)
class TabletopSettings:
    margin_m: float = 0.12  # beyond the workspace area (Workspace.half_extent): objects pushed or rolled a little
    min_height_m: float = 0.01  # above the table: clear of depth noise and the camera pose's error (≈ 5 mm)
    max_height_m: float = 0.35
    min_pixels: int = 40  # smaller blobs are noise


def above_table(depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, centre: Sequence[float], half_extent: Sequence[float],
                settings: TabletopSettings = TabletopSettings()) -> np.ndarray:
    """(H, W) bool: pixels of ``depth`` (H, W) metres (0 = none) whose points stand on the table in the workspace area.

    The area is ``centre`` (3,) ± ``half_extent`` (2,) metres (the Workspace's) plus the
    settings' margin; ``K`` (3, 3) and ``T_base_cam`` (4, 4) are the frame's. Blobs under
    ``min_pixels`` are dropped.
    """
    extent = np.asarray(half_extent, dtype=np.float64) + settings.margin_m
    mask = workspace_mask(depth, K, T_base_cam, centre, tuple(extent), settings.max_height_m, settings.min_height_m)
    n, labels, stats, _ = cv2.connectedComponentsWithStats(mask.astype(np.uint8), connectivity=8)
    keep = np.zeros(n, bool)
    keep[1:] = stats[1:, cv2.CC_STAT_AREA] >= settings.min_pixels
    return keep[labels]


def tabletop_centre(depth: np.ndarray, K: np.ndarray, T_base_cam: np.ndarray, centre: Sequence[float], half_extent: Sequence[float],
                    settings: TabletopSettings = TabletopSettings()) -> np.ndarray | None:
    """(3,) base-frame point on the table under the middle of what stands on it (median x, y; z = 0), or None if nothing does.

    Where the camera should look: the clutter's (or the single object's) own centre
    rather than the workspace's.
    """
    mask = above_table(depth, K, T_base_cam, centre, half_extent, settings)
    if not mask.any():
        return None
    pts = transform_points(T_base_cam, backproject(np.asarray(depth, dtype=np.float64), K)[mask])
    return np.array([float(np.median(pts[:, 0])), float(np.median(pts[:, 1])), 0.0])
