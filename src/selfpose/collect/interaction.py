"""The robot's move between two scenes: push an object or grasp and place it, then check that the scene changed.

What the loop knows of the objects is only its estimates (``T_base_obj`` per
object, the last tracked poses that passed the gate); the motion planner's
collision scene is built from those, never from the world's truth. Whether the
interaction changed anything is judged the way a robot can: the standard view's
depth over the workspace, before and after.
"""

from __future__ import annotations

import time
from collections.abc import Mapping
from dataclasses import dataclass, field

import numpy as np

from selfpose.collect.waypoints import DEFAULT_POLICY, ViewPolicy, reachable_views
from selfpose.interaction.grasp_place import GraspPlaceSettings, grasp_and_place
from selfpose.interaction.grasps import object_grasps
from selfpose.interaction.planning import CollisionScene, EstimatedObject, MotionPlanner, PlannerSettings, SceneSettings
from selfpose.interaction.push import PushSettings, push, scene_changed, workspace_mask
from selfpose.interfaces import Camera, CommandRefused, Robot, Workspace
from selfpose.objects.model import ObjectModel


@dataclass(frozen=True)
class InteractionSettings:
    grasp: GraspPlaceSettings = GraspPlaceSettings()
    push: PushSettings = PushSettings()
    planner: PlannerSettings = PlannerSettings()
    grasps_per_object: int = 100  # the paper's precomputed grasps
    change_margin_m: float = 0.07  # the area compared before and after: the workspace area (Workspace.half_extent) and this
    max_object_height_m: float = 0.3
    fall_back_to_push: bool = True  # a grasp that cannot even start (no grasp, IK, plan) becomes a push


@dataclass
class InteractionOutcome:
    """What an interaction did: its kind, target, success, the reason of a failure, whether the scene changed, times (s)."""

    kind: str
    target: str | None
    success: bool
    reason: str
    changed: bool = False
    times: dict[str, float] = field(default_factory=dict)
    detail: dict = field(default_factory=dict)

    def as_record(self) -> dict:
        return {"kind": self.kind, "target": self.target, "success": self.success, "reason": self.reason,
                "changed": self.changed, "times": {k: round(v, 3) for k, v in self.times.items()}, **self.detail}


class Interactor:
    """Pushes and grasps for the collection loop, through the robot's interface and the estimated scene."""

    def __init__(self, robot: Robot, camera: Camera, workspace: Workspace, models: Mapping[str, ObjectModel],
                 settings: InteractionSettings = InteractionSettings(), policy: ViewPolicy = DEFAULT_POLICY, cache_dir=None):
        self.robot, self.camera, self.workspace = robot, camera, workspace
        self.models = dict(models)
        self.settings = settings
        self.policy = policy
        self.cache_dir = cache_dir
        self.planner = MotionPlanner(CollisionScene(SceneSettings(), T_hand_cam=robot.T_hand_cam), robot.joint_limits, settings.planner)
        self._grasps: dict[str, list] = {}

    def grasps(self, name: str) -> list:
        if name not in self._grasps:
            self._grasps[name] = object_grasps(self.models[name], self.settings.grasps_per_object, cache_dir=self.cache_dir)
        return self._grasps[name]

    def _standard_view(self):
        views, _ = reachable_views(self.robot, [self.policy.standard_view(self.workspace.centre)])
        return views[0] if views else None

    def _depth(self):
        view = self._standard_view()
        if view is None:
            return None
        self.robot.move_to_joints(view.joints)
        return self.camera.capture()

    def interact(self, kind: str, estimates: Mapping[str, np.ndarray | None], rng: np.random.Generator) -> InteractionOutcome:
        """``kind`` "push" or "grasp" one object (chosen at random among those with an estimate) and check the scene changed."""
        s = self.settings
        t0 = time.perf_counter()
        if kind not in ("grasp", "push"):
            raise ValueError(f"interaction kind must be push or grasp, got {kind!r}")
        known = {n: T for n, T in estimates.items() if T is not None and n in self.models}
        if not known:
            return InteractionOutcome(kind, None, False, "no estimate")
        name = str(rng.choice(sorted(known)))
        target = EstimatedObject(name, self.models[name], known[name])
        others = [EstimatedObject(n, self.models[n], T) for n, T in known.items() if n != name]
        before = self._depth()
        t1 = time.perf_counter()
        times = {"look": t1 - t0}
        detail: dict = {}
        try:
            kind, success, reason, detail = self._act(kind, name, target, others, rng, times, t1)
        except CommandRefused as e:  # the run goes on; the reason is logged
            success, reason, detail = False, "robot refused", {"error": f"{type(e).__name__}: {e}"}
        t3 = time.perf_counter()
        after = self._depth()
        changed = False
        if before is not None and after is not None:
            extent = tuple(np.asarray(self.workspace.half_extent, dtype=np.float64) + s.change_margin_m)
            mask = workspace_mask(before.depth, before.K, before.T_base_cam, self.workspace.centre, extent, s.max_object_height_m)
            changed = scene_changed(before.depth, after.depth, mask)
        times["look"] += time.perf_counter() - t3
        times["total"] = time.perf_counter() - t0
        return InteractionOutcome(kind, name, success, reason, changed, times, detail)

    def _act(self, kind, name, target, others, rng, times, t1):
        """Carry out the grasp (falling back to a push) or the push: (kind done, success, reason, detail)."""
        s = self.settings
        detail: dict = {}
        if kind == "grasp":
            res = grasp_and_place(self.robot, self.workspace, self.planner, target, self.grasps(name), others, rng, s.grasp)
            success, reason = res.success, res.reason
            detail = {"grasp_index": res.grasp_index, "rejected": res.rejected, "plan_s": round(res.times.get("plan", 0.0), 3)}
            times["grasp"] = time.perf_counter() - t1
            if not success and s.fall_back_to_push and reason in ("no grasp", "no IK", "collision", "no plan"):
                detail["grasp_failed"] = reason
                t2 = time.perf_counter()
                res = push(self.robot, self.workspace, self.planner, target, others, rng, s.push)
                kind, success, reason = "push", res.executed, res.reason
                times["push"] = time.perf_counter() - t2
        else:
            res = push(self.robot, self.workspace, self.planner, target, others, rng, s.push)
            success, reason = res.executed, res.reason
            detail = {"rejected": res.rejected}
            times["push"] = time.perf_counter() - t1
        return kind, success, reason, detail
