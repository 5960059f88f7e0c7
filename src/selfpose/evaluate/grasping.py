"""The grasping experiment (paper IV-C, Table II): clear clutter into a bin, object by object, judged by the world.

Protocol (:func:`grasping_trials`), as the paper runs it on the real robot:

- ``scenes`` clutter scenes of ``objects_per_scene`` objects, drawn per scene from
  the seed (which objects, and the order they are picked in) and put out by the
  workspace with a fixed seed per scene;
- one trial per object, in that drawn order, except that an object for which no
  grasp could even start (every candidate unreachable or colliding, before
  the arm moved) is tried again once the others are gone, its trial's times
  summed over both tries. Before each grasp the camera takes
  the standard view (about 0.5 m, 55°) and every object still on the table that
  has a pose is re-evaluated there (the gate, after SDF refinement). Every
  object without a pose or whose pose failed is initialized again, all in one
  call (posed together, one explains another's occlusion), and again on a
  fresh frame while the target has not passed and its initialization budget
  (45 s of wall clock spent on it, as the paper allows) lasts; else the trial
  fails with ``"init timeout"``. The neighbours are the obstacles the planner
  must avoid: each gets ``obstacle_budget_s`` (10 s, the tracker's
  re-initialization budget) per call, since its pose only keeps the arm off
  it; one that failed keeps its last verified pose, one never verified is left
  out;
- grasp-and-place with the bin as the place goal
  (:func:`~selfpose.interaction.grasp_place.grasp_and_place` with a
  :class:`~selfpose.interaction.grasp_place.Bin` made from the cell's
  configuration, never from the world's truth); no in-hand turn;
- the world's oracle judges: the trial succeeds when the object ends in the bin
  (its middle within the inner walls, its lowest point below the rim). A grasp
  that let go over the bin but whose object landed elsewhere is ``"dropped"``,
  one that binned another object instead (a pose on the wrong object) is
  ``"wrong object"``; other failures carry the grasp's reason (``"no IK"``,
  ``"collision"``, ``"no plan"``, ``"slipped"``, ``"no drop"``, ...) or
  ``"robot refused"``;
- then a person takes the object away (from the bin, or wherever it ended), so
  every object gets one trial and the next trial sees what is left; an object
  binned by another's trial is taken out with it and gets no trial of its own.

Times per trial: ``init_s`` is wall clock from the capture of the trial's frame
until the target's pose passed: the re-evaluation of every object, then the
target's own share of the initialization calls (the initializer times each
object's stages) and the fresh frames taken for it; the budget is on this
time, judged after the call in progress ends; ``obstacles_s`` the neighbours' share of those calls; ``grasp_s`` the
grasp's computing time (IK, collision checks, planning: wall clock) plus the
robot's motion time on the simulated clock (simulation runs at its own speed,
so wall clock of the motions would measure this machine, not the robot).

The robot side of a trial (:class:`TrialRunner`) sees the cell only through
:mod:`selfpose.interfaces` and an estimator; only :func:`grasping_trials`
holds the world, to put objects out, to judge and to take objects away.
"""

from __future__ import annotations

import dataclasses
import math
import time
from collections import Counter
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np

from selfpose.collect.waypoints import DEFAULT_POLICY, ReachableView, ViewPolicy, reachable_views
from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.initialization import InitSettings, ObjectPose, PoseInitializer
from selfpose.estimation.verified import VerifiedPoses, reverify
from selfpose.evaluate.results import Section, Table
from selfpose.geometry import invert, transform_points
from selfpose.interaction.grasp_place import Bin, GraspPlaceSettings, InteractionResult, grasp_and_place
from selfpose.interaction.grasps import object_grasps
from selfpose.interaction.planning import CollisionScene, EstimatedObject, MotionPlanner, PlannerSettings, SceneSettings
from selfpose.interfaces import Camera, CommandRefused, Frame, Robot, Workspace
from selfpose.objects.model import ObjectModel
from selfpose.world.config import BinConfig, WorldConfig
from selfpose.world.factory import SimWorld, make_world

#: the reasons a trial can fail with, besides the grasp's own (interaction.grasp_place.REASONS)
TRIAL_REASONS = ("ok", "init timeout", "dropped", "wrong object", "robot refused")
#: the paper's Table II (real robot, 30 trials): success %, init time per object mean and std (s), init + grasp (s)
PAPER = {
    "synthetic only": {"success_pct": 46.7, "init_s": 10.04, "init_std_s": 15.98, "init_grasp_s": 21.27},
    "fine-tuned": {"success_pct": 86.7, "init_s": 4.48, "init_std_s": 5.71, "init_grasp_s": 15.47},
}


def cell_with_bin(seed: int = 0) -> WorldConfig:
    """The default cell with its bin put out (the grasping trials' world)."""
    return dataclasses.replace(WorldConfig(seed=seed), bin=BinConfig(enabled=True))


def bin_of(config: BinConfig, drop_clearance_m: float = 0.03) -> Bin:
    """The pipeline's description of the cell's bin: the configured numbers, as an installer would enter them."""
    return Bin(tuple(config.centre), tuple(config.inner_size), config.height, config.wall, drop_clearance_m)


@dataclass(frozen=True)
class GraspingSettings:
    """The grasping experiment's settings (the paper's by default).

    Attributes:
        scenes: clutter scenes.
        objects_per_scene: objects put out per scene (one trial each).
        trials: stop after this many trials (None: every object of every scene).
        init_budget_s: seconds of wall clock the target's initialization may take before the trial fails (its own
            share of the initialization calls: the initializer times each object's stages).
        obstacle_budget_s: seconds of each neighbour's initialization per call (an obstacle's pose only keeps the arm
            off it: a neighbour no attempt verifies in this time is left out, or keeps its last verified pose).
        init_attempts: filter runs per initialization call, at most (the budget usually ends it first).
        objects: the pool scenes are drawn from (None: the networks' objects).
        seed: scenes, layouts, the world and the grasps' random choices.
        world: the cell (its seed is replaced by ``seed``); its bin must be enabled.
        drop_clearance_m: the held object's lowest point above the bin's rim when let go, metres.
        policy: the standard view.
        grasp: grasp-and-place settings (no in-hand turn: the trials only pick and place).
        planner: motion planner settings.
        scene: the planner's collision model (clearances).
        grasps_per_object: precomputed grasps per object (the paper's 100).
    """

    scenes: int = 6
    objects_per_scene: int = 5
    trials: int | None = None
    init_budget_s: float = 45.0
    obstacle_budget_s: float = 10.0
    init_attempts: int = 100
    objects: tuple[str, ...] | None = None
    seed: int = 0
    world: WorldConfig = field(default_factory=cell_with_bin)
    drop_clearance_m: float = 0.03
    policy: ViewPolicy = DEFAULT_POLICY
    grasp: GraspPlaceSettings = GraspPlaceSettings(rotate_rad=0.0)
    planner: PlannerSettings = PlannerSettings()
    scene: SceneSettings = SceneSettings()
    grasps_per_object: int = 100

    def __post_init__(self) -> None:
        if self.scenes < 1 or self.objects_per_scene < 1:
            raise ValueError(f"need at least one scene of one object, got {self.scenes} scenes of {self.objects_per_scene}")
        if self.init_budget_s <= 0 or self.obstacle_budget_s <= 0:
            raise ValueError(f"the initialization budgets must be positive, got {self.init_budget_s} s (target), {self.obstacle_budget_s} s (obstacles)")
        if not self.world.bin.enabled:
            raise ValueError("the grasping trials drop into the cell's bin: enable world.bin")


# -- estimation, as the trials use it ---------------------------------------------------------

class TrialEstimator(Protocol):
    """What a trial asks of pose estimation (the networks, or a test's stand-in)."""

    def initialize(self, frame: Frame, names: Sequence[str], budgets: Mapping[str, float]) -> dict[str, ObjectPose]:
        """Initialize ``names`` on ``frame``, each within about ``budgets[name]`` seconds: name → pose with its verdict."""

    def reevaluate(self, frame: Frame, poses: Mapping[str, np.ndarray]) -> dict[str, ObjectPose]:
        """Refine and gate known poses (name → ``T_cam_obj`` (4, 4) in ``frame``'s camera): name → pose with its verdict."""


class NetworkEstimator:
    """A :class:`TrialEstimator` over a :class:`PoseInitializer` (the perception networks)."""

    def __init__(self, initializer: PoseInitializer, attempts: int = 100):
        self.initializer = initializer
        self.attempts = attempts

    def initialize(self, frame: Frame, names: Sequence[str], budgets: Mapping[str, float]) -> dict[str, ObjectPose]:
        s = dataclasses.replace(self.initializer.settings, max_attempts=self.attempts)
        return {p.name: p for p in self.initializer(frame.rgb, frame.depth, frame.K, names, settings=s, budgets=budgets)}

    def reevaluate(self, frame: Frame, poses: Mapping[str, np.ndarray]) -> dict[str, ObjectPose]:
        return reverify(self.initializer, frame.rgb, frame.depth, frame.K, poses)


class TruthEstimator:
    """A :class:`TrialEstimator` that answers from the world's truth: the ceiling of the trials (and tests' stand-in).

    Initialization returns every object's true pose in the frame's believed camera (so it is
    true in the robot's base frame); re-evaluation accepts a pose within ``tolerance_m`` of the
    truth and returns the truth for it.
    """

    def __init__(self, world: SimWorld, tolerance_m: float = 0.02):
        self.world = world
        self.tolerance_m = tolerance_m
        self.calls: list[tuple[str, ...]] = []
        self.reevaluated: list[tuple[str, ...]] = []

    def truth(self, frame: Frame, name: str) -> np.ndarray:
        """``T_cam_obj`` (4, 4) of ``name`` now, in ``frame``'s believed camera."""
        iid = next(o.instance_id for o in self.world.oracle.objects() if o.name == name)
        return invert(frame.T_base_cam) @ self.world.oracle.T_base_obj(iid)

    def initialize(self, frame: Frame, names: Sequence[str], budgets: Mapping[str, float]) -> dict[str, ObjectPose]:
        self.calls.append(tuple(names))
        return {n: ObjectPose(n, self.truth(frame, n), Verdict(True, 1.0, 0.0, 100), attempts=1, method="truth") for n in names}

    def reevaluate(self, frame: Frame, poses: Mapping[str, np.ndarray]) -> dict[str, ObjectPose]:
        self.reevaluated.append(tuple(poses))
        out = {}
        for n, T in poses.items():
            true = self.truth(frame, n)
            ok = bool(np.linalg.norm(T[:3, 3] - true[:3, 3]) < self.tolerance_m)
            # a pose that passes comes back exact, as a perfect refinement would make it
            out[n] = ObjectPose(n, true if ok else T, Verdict(ok, 1.0, 0.0, 100, "" if ok else "moved"), method="truth")
        return out


# -- one trial, robot side ----------------------------------------------------------------------

@dataclass
class Trial:
    """One grasping trial.

    Attributes:
        scene: scene index; object: the target's catalog name.
        success: the object ended in the bin (the world's judgement).
        reason: ``"ok"``, ``"init timeout"``, ``"dropped"``, ``"robot refused"`` or the grasp's reason.
        init_s: wall seconds until the target's pose passed the gate (or its budget ran out), its neighbours' share
            of the initialization calls left out.
        obstacles_s: wall seconds of those calls spent on the neighbours initialized with the target.
        grasp_s: grasp computing (wall) plus motion (robot clock) seconds; NaN when no grasp was tried.
        reevaluated: objects whose known pose was re-evaluated before this grasp.
        reinitialized: objects initialized again before this grasp (no pose, or their pose failed).
        init_calls: initialization calls for the target.
        detail: the grasp's fields (rejected candidates, plan time, ...) and the judgement's numbers.
    """

    scene: int
    object: str
    success: bool
    reason: str
    init_s: float
    obstacles_s: float = 0.0
    grasp_s: float = float("nan")
    reevaluated: list[str] = field(default_factory=list)
    reinitialized: list[str] = field(default_factory=list)
    init_calls: int = 0
    detail: dict[str, Any] = field(default_factory=dict)

    @property
    def total_s(self) -> float:
        """Initialization (target and obstacles) plus grasp, seconds (NaN when no grasp was tried)."""
        return self.init_s + self.obstacles_s + self.grasp_s


@dataclass
class PickAttempt:
    """What the robot side of a trial did, before the world judges it."""

    initialized: bool
    init_s: float
    obstacles_s: float
    init_calls: int
    reevaluated: list[str]
    reinitialized: list[str]  # no pose, or its pose failed the re-evaluation
    grasp: InteractionResult | None = None
    grasp_robot_s: float = 0.0  # the robot's clock over the grasp-and-place
    refused: str = ""


class TrialRunner:
    """The robot side of the trials: look, re-evaluate, re-initialize, grasp into the bin (interfaces only).

    Keeps each object's latest verified pose in the base frame over the trials of a scene.
    ``clock`` is the robot's clock in seconds (a real robot: ``time.monotonic``; the
    simulated one runs at its own speed), to time the grasps' motions.
    """

    def __init__(self, robot: Robot, camera: Camera, workspace: Workspace, estimator: TrialEstimator,
                 models: Mapping[str, ObjectModel], into_bin: Bin, settings: GraspingSettings,
                 clock: Callable[[], float] = time.monotonic, cache_dir=None):
        self.robot, self.camera, self.workspace = robot, camera, workspace
        self.clock = clock
        self.estimator = estimator
        self.models = dict(models)
        self.bin = into_bin
        self.settings = settings
        self.cache_dir = cache_dir
        self.planner = MotionPlanner(CollisionScene(settings.scene, T_hand_cam=robot.T_hand_cam), robot.joint_limits, settings.planner)
        self.known = VerifiedPoses()
        self._grasps: dict[str, list] = {}
        self._view: ReachableView | None = None

    def close(self) -> None:
        self.planner.scene.close()

    def new_scene(self) -> None:
        self.known.clear()

    def view(self) -> ReachableView:
        if self._view is None:
            views, _ = reachable_views(self.robot, [self.settings.policy.standard_view(self.workspace.centre)])
            if not views:
                raise RuntimeError("the arm cannot reach the standard view")
            self._view = views[0]
        return self._view

    def look(self) -> Frame:
        self.robot.move_to_joints(self.view().joints)
        return self.camera.capture()

    def grasps(self, name: str) -> list:
        if name not in self._grasps:
            self._grasps[name] = object_grasps(self.models[name], self.settings.grasps_per_object, cache_dir=self.cache_dir)
        return self._grasps[name]

    def budgets(self, names: Sequence[str], target: str | None = None, target_s: float = 0.0) -> dict[str, float]:
        """Seconds per object of an initialization call: ``target_s`` for the target, the obstacle budget for its neighbours."""
        return {n: target_s if n == target else self.settings.obstacle_budget_s for n in names}

    def pick(self, target: str, rng: np.random.Generator) -> PickAttempt:
        """One trial's robot side: the target's pose within the budget, then grasp it into the bin."""
        s = self.settings
        on_table = self.workspace.names()
        self.known.keep_only(on_table)
        frame = self.look()
        t0 = time.perf_counter()
        reevaluated = sorted(self.known.poses)
        failed = self.known.remember(self.estimator.reevaluate(frame, self.known.in_camera(frame.T_base_cam)).values(), frame.T_base_cam)
        pending = [n for n in on_table if n not in self.known.poses or n in failed]
        attempt = PickAttempt(False, 0.0, 0.0, 0, reevaluated, sorted(pending))
        # every object that failed is initialized again, in one call: posed together, one explains another's occlusion
        # (the target alone, its neighbours unposed, timed out 6 times in 30 trials); the target's budget counts its own seconds
        spent = time.perf_counter() - t0  # the re-evaluation counts: it is how the target's pose was checked
        while target in pending and spent < s.init_budget_s:
            attempt.init_calls += 1
            t1 = time.perf_counter()
            poses = self.estimator.initialize(frame, pending, self.budgets(pending, target, s.init_budget_s - spent))
            wall = time.perf_counter() - t1
            own = poses[target].total_time or wall / len(pending)  # an estimator that reports no times: its share of the call
            spent += own
            attempt.obstacles_s += wall - own
            pending = self.known.remember(poses.values(), frame.T_base_cam)
            if target in pending and spent < s.init_budget_s:
                t1 = time.perf_counter()
                frame = self.look()  # it gave up before its budget ran out: a fresh frame for the next try
                spent += time.perf_counter() - t1
        attempt.init_s = spent
        attempt.initialized = target not in pending and spent <= s.init_budget_s
        if not attempt.initialized:
            self.known.poses.pop(target, None)
            return attempt
        if pending:  # the target passed its re-evaluation, some neighbours did not
            t1 = time.perf_counter()
            self.known.remember(self.estimator.initialize(frame, pending, self.budgets(pending)).values(), frame.T_base_cam)
            attempt.obstacles_s += time.perf_counter() - t1
        obstacles = [EstimatedObject(n, self.models[n], T) for n, T in self.known.poses.items() if n != target]
        grasp_settings = dataclasses.replace(s.grasp, view_joints=tuple(self.view().joints))
        t_robot = self.clock()
        try:
            attempt.grasp = grasp_and_place(self.robot, self.workspace, self.planner, EstimatedObject(target, self.models[target], self.known.poses[target]),
                                            self.grasps(target), obstacles, rng, grasp_settings, into_bin=self.bin)
        except CommandRefused as e:  # the trial fails with its reason; the run goes on
            attempt.refused = f"{type(e).__name__}: {e}"
        attempt.grasp_robot_s = self.clock() - t_robot
        if attempt.grasp is None or attempt.grasp.grasp_index is not None:  # the arm went for it: where it is now is unknown
            self.known.poses.pop(target, None)
        return attempt


# -- the experiment -------------------------------------------------------------------------------

@dataclass
class GraspingResult:
    """The trials of one network set, with the settings they ran with."""

    label: str
    trials: list[Trial]
    wall_s: float = 0.0
    settings: dict[str, Any] = field(default_factory=dict)

    @property
    def success_rate(self) -> float:
        return float(np.mean([t.success for t in self.trials])) if self.trials else float("nan")

    def init_times(self) -> np.ndarray:
        """(N,) every trial's initialization time, seconds (timeouts at the time they took)."""
        return np.array([t.init_s for t in self.trials], dtype=np.float64)

    def grasp_times(self) -> np.ndarray:
        """(M,) grasp durations of the trials that tried a grasp, seconds."""
        return np.array([t.grasp_s for t in self.trials if math.isfinite(t.grasp_s)], dtype=np.float64)

    def total_times(self) -> np.ndarray:
        """(M,) initialization plus grasp of the trials that tried a grasp, seconds."""
        return np.array([t.total_s for t in self.trials if math.isfinite(t.grasp_s)], dtype=np.float64)

    def failures(self) -> Counter:
        return Counter(t.reason for t in self.trials if not t.success)

    def summary(self) -> dict[str, float]:
        return {"trials": len(self.trials), "success_pct": 100 * self.success_rate, "init_s": _mean(self.init_times()),
                "init_std_s": _std(self.init_times()), "init_grasp_s": _mean(self.total_times()), "grasp_s": _mean(self.grasp_times()),
                "obstacles_s": _mean(np.array([t.obstacles_s for t in self.trials]))}


def scene_objects(pool: Sequence[str], count: int, seed: int, scene: int) -> list[str]:
    """The objects of scene ``scene`` in the order they are picked: ``count`` of ``pool`` drawn without replacement."""
    if count > len(pool):
        raise ValueError(f"a scene of {count} objects needs as many distinct objects; the pool has {len(pool)}")
    rng = np.random.default_rng((seed, scene))
    return [pool[i] for i in rng.permutation(len(pool))[:count]]


def in_bin(into_bin: Bin, model: ObjectModel, T_base_obj: np.ndarray, hull: np.ndarray | None = None) -> bool:
    """Whether the object at ``T_base_obj`` (4, 4) lies in the bin: its middle within the inner walls, its lowest point below the rim."""
    v = transform_points(T_base_obj, model.hull_vertices() if hull is None else hull)
    middle = 0.5 * (v.min(axis=0) + v.max(axis=0))
    return bool(into_bin.holds(np.array([middle[0], middle[1], v[:, 2].min()]))[0])


def grasping_trials(perception, catalog, settings: GraspingSettings = GraspingSettings(), *, label: str = "synthetic only",
                    estimator: Callable[[Any], TrialEstimator] | None = None, cache_dir=None,
                    progress: Callable[[Trial], None] | None = None) -> GraspingResult:
    """Run the grasping protocol (module docstring) in a fresh simulated cell; the world judges every trial.

    Args:
        perception: the networks (:class:`~selfpose.perception.models.PerceptionModels`); may be None
            when ``estimator`` is given.
        catalog: object models (``get(name)``, ``names()``, ``in``), for the world and the grasps.
        settings: see :class:`GraspingSettings`.
        label: the network set's name in the tables ("synthetic only", "fine-tuned", ...).
        estimator: ``world -> TrialEstimator`` (tests pass stand-ins that read the world's truth);
            default: a :class:`NetworkEstimator` on ``perception``.
        cache_dir: cache root for grasps, SDFs and world assets.
        progress: called with every finished trial.
    """
    s = settings
    pool = list(s.objects or (perception.objects if perception is not None else catalog.names()))
    models = {n: catalog.get(n) for n in pool}
    into_bin = bin_of(s.world.bin, s.drop_clearance_m)
    hulls = {n: m.hull_vertices() for n, m in models.items()}
    trials: list[Trial] = []
    t_start = time.perf_counter()
    world_config = dataclasses.replace(s.world, seed=s.seed)
    with make_world(world_config, catalog, cache_dir=cache_dir) as world:
        initializer = None
        if estimator is None:
            initializer = PoseInitializer(perception, InitSettings(), cache_dir=cache_dir)
            make = NetworkEstimator(initializer, s.init_attempts)
        else:
            make = estimator(world)
        runner = TrialRunner(world.robot, world.camera, world.workspace, make, models, into_bin, s, clock=lambda: world.time, cache_dir=cache_dir)
        try:
            for scene in range(s.scenes):
                if s.trials is not None and len(trials) >= s.trials:
                    break
                world.workspace.clear()
                names = scene_objects(pool, s.objects_per_scene, s.seed, scene)
                world.workspace.present(names=names, seed=s.seed * 7919 + scene)
                runner.new_scene()
                queue, first_tries, k = list(names), {}, 0
                while queue and (s.trials is None or len(trials) < s.trials):
                    target = queue.pop(0)
                    if target not in world.workspace.names():
                        continue  # a person took it out of the bin with an earlier trial's object
                    trial, gone = _trial(world, runner, scene, target, into_bin, hulls, np.random.default_rng((s.seed, scene, k)))
                    k += 1
                    if trial.detail.get("untouched") and target not in first_tries and len(world.workspace.names()) > 1:
                        first_tries[target] = trial  # no grasp it could start: try again once the others are gone
                        queue.append(target)
                        continue
                    if target in first_tries:
                        trial = _merged(first_tries[target], trial)
                    for iid in gone:  # a person empties the bin and takes the target away, wherever it ended
                        world.workspace.remove(iid)
                    trials.append(trial)
                    if progress is not None:
                        progress(trial)
        finally:
            runner.close()
            if initializer is not None:
                initializer.close()
    return GraspingResult(label, trials, time.perf_counter() - t_start, _settings_record(s))


def _trial(world: SimWorld, runner: TrialRunner, scene: int, target: str, into_bin: Bin, hulls: Mapping[str, np.ndarray],
           rng: np.random.Generator) -> tuple[Trial, list[int]]:
    """Run one trial with the robot side, then judge it from the world's truth: (trial, instances a person takes away)."""
    iid = next(o.instance_id for o in world.oracle.objects() if o.name == target)
    attempt = runner.pick(target, rng)
    trial = Trial(scene, target, False, "init timeout", attempt.init_s, attempt.obstacles_s, reevaluated=attempt.reevaluated,
                  reinitialized=attempt.reinitialized, init_calls=attempt.init_calls)
    if attempt.initialized:
        g = attempt.grasp
        if g is not None:
            trial.grasp_s = g.times["select"] + g.times["plan"] + attempt.grasp_robot_s
            trial.detail = {"grasp_reason": g.reason, "grasp_index": g.grasp_index, "rejected": g.rejected,
                            "select_s": round(g.times["select"], 3), "plan_s": round(g.times["plan"], 3),
                            "robot_s": round(attempt.grasp_robot_s, 3), "returned": g.returned, "untouched": g.grasp_index is None}
        world.robot.move_to_joints(runner.view().joints)  # as the next look would: what was let go has landed by then
        T = world.oracle.T_base_obj(iid)
        trial.success = in_bin(into_bin, runner.models[target], T, hulls[target])
        trial.detail["final_xyz_m"] = [round(float(x), 4) for x in T[:3, 3]]
    binned = [o for o in world.oracle.objects() if o.instance_id != iid and in_bin(into_bin, o.model, world.oracle.T_base_obj(o.instance_id), hulls.get(o.name))]
    if binned:
        trial.detail["also_binned"] = [o.name for o in binned]
    if trial.success:
        trial.reason = "ok"
    elif attempt.refused:
        trial.reason, trial.detail["error"] = "robot refused", attempt.refused
    elif attempt.grasp is not None:
        trial.reason = ("wrong object" if binned else "dropped") if attempt.grasp.reason == "ok" else attempt.grasp.reason
    return trial, [iid, *(o.instance_id for o in binned)]


def _merged(first: Trial, final: Trial) -> Trial:
    """One trial of an object tried twice (no grasp could start the first time): its times summed, the final outcome."""
    return dataclasses.replace(final, init_s=first.init_s + final.init_s, obstacles_s=first.obstacles_s + final.obstacles_s,
                               grasp_s=first.grasp_s + final.grasp_s, init_calls=first.init_calls + final.init_calls,
                               detail={**final.detail, "deferred": {"reason": first.reason, "rejected": first.detail.get("rejected")}})


def _settings_record(s: GraspingSettings) -> dict[str, Any]:
    return {"scenes": s.scenes, "objects_per_scene": s.objects_per_scene, "trials": s.trials, "init_budget_s": s.init_budget_s,
            "obstacle_budget_s": s.obstacle_budget_s, "seed": s.seed, "objects": list(s.objects) if s.objects else None,
            "bin": dataclasses.asdict(s.world.bin), "drop_clearance_m": s.drop_clearance_m}


def _mean(x: np.ndarray) -> float:
    return float(np.mean(x)) if len(x) else float("nan")


def _std(x: np.ndarray) -> float:
    return float(np.std(x)) if len(x) else float("nan")


# -- results ----------------------------------------------------------------------------------------

TABLE_COLUMNS = ["network set", "trials", "success rate [%]", "mean init time per object [s]", "init time std [s]",
                 "mean init + grasp time [s]", "mean grasp duration [s]"]


def grasping_section(results: Sequence[GraspingResult], note: str = "") -> Section:
    """Table II and the failures by reason, one row (column) per network set, as a report section."""
    rows = []
    for r in results:
        m = r.summary()
        rows.append([r.label, m["trials"], _round(m["success_pct"], 1), _round(m["init_s"], 2), _round(m["init_std_s"], 2),
                     _round(m["init_grasp_s"], 2), _round(m["grasp_s"], 2)])
    table = Table("Grasping trials (Table II)", TABLE_COLUMNS, rows,
                  note="init time: wall clock until the target's pose passed the gate, over every trial (timeouts at what they took); "
                       "grasp: computing (wall) plus motion (robot clock), over the trials that tried one; init + grasp includes "
                       "re-initializing failed neighbours. The paper (real robot, 30 trials): synthetic only 46.7%, 10.04 s (std 15.98), "
                       "21.27 s; fine-tuned 86.7%, 4.48 s (std 5.71), 15.47 s.")
    reasons = sorted({k for r in results for k in r.failures()}, key=lambda k: -sum(r.failures()[k] for r in results))
    failures = Table("Failed trials by reason", ["reason", *(r.label for r in results)],
                     [[k, *(r.failures()[k] for r in results)] for k in reasons])
    text = ["Pick each object of a clutter scene and drop it into a bin; before each grasp every object is re-evaluated at "
            "the standard view and re-initialized if its evaluation fails; 45 s to initialize an object, else the trial fails. "
            "The simulated world judges whether the object ended in the bin."]
    if note:
        text.append(note)
    figures = {"results": [{"label": r.label, "summary": r.summary(), "wall_s": r.wall_s, "settings": r.settings,
                            "trials": [_trial_record(t) for t in r.trials]} for r in results], "paper": PAPER}
    return Section("grasping", "Grasping trials", text=text, tables=[table, failures], figures=figures, order=40)


def _trial_record(t: Trial) -> dict[str, Any]:
    d = dataclasses.asdict(t)
    d["total_s"] = t.total_s
    return {k: (round(v, 3) if isinstance(v, float) and math.isfinite(v) else v) for k, v in d.items()}


def _round(x: float, digits: int) -> float | None:
    return round(float(x), digits) if math.isfinite(x) else None
