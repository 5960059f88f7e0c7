"""Errors of pose estimates on a frame of the simulated world (evaluation only: it reads the world's truth).

The harness (``selfpose estimate --world --evaluate``, ``make demo``) hands
over the world and the frame it captured; the truth of that frame stays in
here, so no harness code ever holds the oracle.
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence

from selfpose.estimation.initialization import ObjectPose
from selfpose.evaluate.estimation import PoseErrors, match_truth
from selfpose.interfaces import Frame
from selfpose.objects.model import ObjectModel
from selfpose.world.factory import SimWorld


def world_pose_errors(world: SimWorld, frame: Frame, results: Sequence[ObjectPose], models: Mapping[str, ObjectModel]) -> dict[str, PoseErrors]:
    """Per object name: the errors (metres, degrees) of its estimate against the truth when ``frame`` was exposed.

    ``world`` must be the (still open) world that captured ``frame``; an object
    without an estimate, or that the world does not hold, gets ``PoseErrors.missing()``.
    """
    truth = world.oracle.truth(frame)
    return {r.name: match_truth(r.name, r.T_cam_obj, truth.T_cam_obj, truth.names, models[r.name])[1] for r in results}
