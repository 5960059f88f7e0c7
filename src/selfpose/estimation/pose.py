"""One object's pose result: the pose, the gate's verdict, how it was found and the time it took."""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from selfpose.estimation.evaluation import Verdict

STAGES = ("segmentation", "filter", "refinement", "evaluation")


@dataclass
class ObjectPose:
    """The result for one object: pose (None if none was found), verdict, how it was found, time per stage (s)."""

    name: str
    T_cam_obj: np.ndarray | None
    verdict: Verdict
    attempts: int = 0
    method: str = ""  # "detection" or "global" (the last attempt's)
    times: dict[str, float] = field(default_factory=lambda: dict.fromkeys(STAGES, 0.0))
    filter_score: float = float("nan")
    T_filter: np.ndarray | None = None  # the last attempt's filter estimate, before refinement

    @property
    def accepted(self) -> bool:
        return self.verdict.accepted

    @property
    def shape_passed(self) -> bool:
        """Accepted, or confirmed by depth alone (a shape-only candidate for scene fusion)."""
        return self.verdict.shape_passed

    @property
    def total_time(self) -> float:
        return float(sum(self.times.values()))
