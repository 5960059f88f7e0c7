"""The self-labelling loop (paper IV-A): present, initialize, track over way points saving verified frames, interact, repeat.

One *scene* is one arrangement of objects on the table and one BOP scene in the
dataset. For each scene:

1. objects are put out by the :class:`~selfpose.interfaces.Workspace` as the
   curriculum says (the paper's: first scenes hold one object each, so
   initialization, globally if segmentation finds nothing, faces no clutter;
   then clutter of several objects), or the scene is what the previous
   scene's interaction left;
2. the camera takes the standard view and every object's pose is initialized;
   while no object has a pose to start from, the workspace rearranges the table
   (a human intervention, counted as the paper counts them) and the robot tries
   again, up to a limit;
3. the camera sweeps the way points (:class:`~selfpose.collect.waypoints.ViewPolicy`)
   while every object is tracked, and an object without a pose is initialized
   again from the way points as the sweep goes on (so a scene whose start
   found nothing is still swept); the frames are buffered, not written;
4. the scene is static, so every object has one pose in the base frame: scene
   fusion (:mod:`selfpose.estimation.fusion`) takes every view whose gate passed
   it, finds the views that agree, refines one pose against the depth of all of
   them, and labels the object in every frame where that pose explains the
   depth, frames the single-frame gate failed included; an object whose views
   do not agree gets no label in the scene, and the run log says why. An object
   whose colour fails everywhere (its look differs from its model) goes on from
   poses that depth alone confirms (shape-only candidates; no human intervention
   for them) and is labelled only when fusion accepts it by depth and silhouette
   across the views. A frame
   is saved, with masks rendered from the labels, when it holds a label
   (``labels="per_frame"``: when every object's own pose passed the gate, the
   loop before fusion);
5. the robot pushes an object or grasps and places one, so the next scene is
   new (checked by whether the depth image changed).

The pipeline sees the world only through ``interfaces.py``; ``on_frame`` lets a
harness (a benchmark, a test) score every frame against the world's truth
without the loop ever holding it; it is called for every tracked frame once its
scene is decided. Every scene is written atomically with its run-log record
inside it (a killed run loses at most the scene in progress, and a scene whose
folder is final is never collected again), and a run log (JSONL, one record per
scene) lets a new run resume where the last one stopped.
"""

from __future__ import annotations

import json
import os
import shutil
import time
from collections.abc import Callable, Mapping, Sequence
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from selfpose.collect.errors import CollectError
from selfpose.collect.interaction import Interactor
from selfpose.collect.tabletop import TabletopSettings, above_table, tabletop_centre
from selfpose.collect.waypoints import DEFAULT_POLICY, ReachableView, ViewPolicy, reachable_views
from selfpose.data.bop import scene_name
from selfpose.data.bop_writer import BopWriter
from selfpose.estimation.evaluation import table_plane
from selfpose.estimation.fusion import FusionSettings, SceneFusion, SceneView
from selfpose.estimation.initialization import ObjectPose, PoseInitializer
from selfpose.estimation.sdf import cached_sdf
from selfpose.estimation.tracking import PoseTracker, TrackedFrame, TrackSettings
from selfpose.estimation.verified import VerifiedPoses
from selfpose.interfaces import Camera, Frame, Robot, Workspace

RUN_LOG = "collect_log.jsonl"
SCENE_RECORD = "collect_record.json"  # a finished scene's run-log record, inside its folder
LABEL_MODES = ("fused", "per_frame")


@dataclass(frozen=True)
class Curriculum:
    """Which objects each scene holds: ``single_object_scenes`` scenes of one object each (in turn), then clutter.

    A clutter setup holds ``clutter_objects`` objects (default 3; None: all) and is changed by
    ``interactions_per_setup`` interactions (each making a new scene) before the
    workspace puts out a fresh setup. Which objects a setup holds
    (``clutter_choice``): ``"fewest_labels"``, those with the fewest labels so
    far (ties drawn at random), so the robot's time goes where its labels are
    fewest (an object whose look differs from its model, which only some views
    label); ``"random"``, drawn at random per setup.
    """

    single_object_scenes: int | None = None  # default: one per object
    clutter_objects: int | None = 3  # None: all; 3 by measurement (docs/collection.md: all five saved 2 of 28 frames in 312 s)
    interactions_per_setup: int = 3
    clutter_choice: str = "fewest_labels"
    focus: str | None = None  # an object every scene holds: the single-object scenes are all of it, each clutter setup holds it (selfpose learn)

    def __post_init__(self) -> None:
        if self.clutter_choice not in ("fewest_labels", "random"):
            raise ValueError(f"clutter_choice must be 'fewest_labels' or 'random', got {self.clutter_choice!r}")

    def plan(self, objects: Sequence[str], index: int, seed: int, labels: Mapping[str, int] | None = None) -> tuple[list[str], bool]:
        """(objects of scene ``index``, whether the workspace must put out a fresh setup for it).

        ``labels``: the labels per object collected so far (``"fewest_labels"`` draws at random without them).
        """
        objects = list(objects)
        if self.focus is not None and self.focus not in objects:
            raise ValueError(f"the curriculum's focus {self.focus!r} is not among the objects {objects}")
        singles = len(objects) if self.single_object_scenes is None else self.single_object_scenes
        if index < singles:
            return [self.focus or objects[index % len(objects)]], True
        k = index - singles
        per_setup = self.interactions_per_setup + 1
        count = min(len(objects), self.clutter_objects or len(objects))
        rng = np.random.default_rng((seed, k // per_setup))
        pool = [n for n in objects if n != self.focus]
        count -= self.focus is not None  # the focus takes one place
        if count >= len(pool):
            names = pool
        elif self.clutter_choice == "fewest_labels" and labels is not None:
            tie = rng.permutation(len(pool))
            names = sorted(pool, key=lambda n: (labels.get(n, 0), tie[pool.index(n)]))[:count]
        else:
            names = rng.choice(pool, size=count, replace=False).tolist() if count > 0 else []
        names = [*names, *([self.focus] if self.focus is not None else [])]
        return sorted(names, key=objects.index), k % per_setup == 0


@dataclass(frozen=True)
class CollectSettings:
    """A collection run's settings; the initializer's and tracker's own settings come with them."""

    scenes: int = 10
    curriculum: Curriculum = Curriculum()
    policy: ViewPolicy = DEFAULT_POLICY
    track: TrackSettings = TrackSettings()
    max_interventions: int = 2  # rearrangements per scene while initialization finds no object to start from
    interaction: str = "alternate"  # "push", "grasp", "alternate" (grasp, push, grasp, ...) or "none"
    single_object_hints: bool = True  # one object on the table: its pixels from depth where segmentation finds nothing
    aim_at_objects: bool = True  # look at (and sweep around) the middle of what stands on the table, not the workspace centre
    aim_min_offset_m: float = 0.02  # re-aim only when the objects' middle is this far from where the view looks
    tabletop: TabletopSettings = TabletopSettings()
    labels: str = "fused"  # "fused": one pose per object per scene from every view (scene fusion); "per_frame": each frame alone
    fusion: FusionSettings = FusionSettings()
    seed: int = 0

    def __post_init__(self) -> None:
        if self.scenes < 1:
            raise ValueError(f"--scenes must be at least 1, got {self.scenes}")
        if self.labels not in LABEL_MODES:
            raise ValueError(f"labels must be one of {', '.join(LABEL_MODES)}, got {self.labels!r}")
        if self.interaction not in ("push", "grasp", "alternate", "none"):
            raise ValueError(f"interaction must be push, grasp, alternate or none, got {self.interaction!r}")


@dataclass
class SceneRecord:
    """What the run log keeps of one scene."""

    index: int
    scene_id: int | None  # BOP scene id (None: nothing was saved)
    objects: list[str]
    fresh_setup: bool
    interventions: int
    initialization: dict[str, dict]  # per object: accepted, method, attempts, s, e, reason, time
    frames: int
    saved_images: int
    instances: dict[str, int]
    reinitializations: int
    skipped_views: int
    times: dict[str, float]
    interaction: dict | None = None
    error: str = ""
    failed_tries: list[dict[str, str]] = field(default_factory=list)  # per initialization that called for a person: object → reason
    fusion: dict[str, dict] = field(default_factory=dict)  # per object: fused or not, why, candidates, inliers, spread, labelled frames
    cell: dict = field(default_factory=dict)  # parallel collection: the worker that collected the scene, its pid, startup and CPU s, peak memory (MB)


@dataclass
class CollectSummary:
    """Totals of a run (including scenes of earlier runs that it resumed)."""

    scenes: int = 0
    images: int = 0
    instances: dict[str, int] = field(default_factory=dict)
    interventions: int = 0
    frames: int = 0
    seconds: float = 0.0
    records: list[SceneRecord] = field(default_factory=list)

    def add(self, r: SceneRecord) -> None:
        self.scenes += 1
        self.images += r.saved_images
        for n, c in r.instances.items():
            self.instances[n] = self.instances.get(n, 0) + c
        self.interventions += r.interventions
        self.frames += r.frames
        self.seconds += r.times.get("total", 0.0)
        self.records.append(r)

    @property
    def instance_count(self) -> int:
        return int(sum(self.instances.values()))


def read_run_log(out: str | os.PathLike) -> list[SceneRecord]:
    """The scene records of ``out``'s run log (a torn last line, from a killed run, is ignored)."""
    path = Path(out) / RUN_LOG
    if not path.is_file():
        return []
    records = []
    for line in path.read_text().splitlines():
        try:
            records.append(SceneRecord(**json.loads(line)))
        except (json.JSONDecodeError, TypeError):
            continue
    return records


def _recover_records(out: Path, writer: BopWriter) -> list[SceneRecord]:
    """The run log's records, after appending those of finished scenes it lacks (a run killed between a scene's rename and its log line).

    A scene's folder and its record become final together: the record is written into
    the folder before the rename. Returns the records in scene order.
    """
    done = read_run_log(out)
    logged = {r.scene_id for r in done if r.scene_id is not None}
    for sid in writer.completed_scenes():
        path = writer.split_dir / scene_name(sid) / SCENE_RECORD
        if sid not in logged and path.is_file():
            record = SceneRecord(**json.loads(path.read_text()))
            _append_log(out, record)
            done.append(record)
    return sorted(done, key=lambda r: r.index)


def _record_bytes(record: SceneRecord) -> bytes:
    return json.dumps(asdict(record), default=_jsonable).encode()


def _append_log(out: Path, record: SceneRecord) -> None:
    with open(out / RUN_LOG, "a") as f:
        f.write(json.dumps(asdict(record), default=_jsonable) + "\n")
        f.flush()
        os.fsync(f.fileno())


def _jsonable(x):
    if isinstance(x, np.generic):
        return x.item()
    if isinstance(x, np.ndarray):
        return x.tolist()
    raise TypeError(f"not JSON serialisable: {type(x).__name__}")


FrameHook = Callable[[Frame, TrackedFrame, bool], None]


class Collector:
    """The collection loop over one robot, camera and workspace; :meth:`run` collects into a BOP dataset.

    Args:
        robot, camera, workspace: the cell, through its interfaces only.
        initializer: pose initialization (a :class:`PoseInitializer`, or anything called
            the same way: ``(rgb, depth, K, names, hints=, support=) -> list[ObjectPose]``).
        interactor: pushes and grasps between scenes (None: the scenes change only
            when the curriculum puts out a fresh setup).
        settings: see :class:`CollectSettings`.
        on_frame: ``(frame, tracked, saved)`` after every tracked frame, for a harness.
        models: name → object model of every object the labels may name (default: the
            initializer's networks' objects).
        tracker_factory: ``seed -> tracker`` with ``start``/``update`` (``hints=``, ``table_z_m=``)/``tracks`` as
            :class:`PoseTracker` (default: a PoseTracker on ``initializer``).
        renderer: the renderer the dataset's masks are drawn with (default: the initializer's).
    """

    def __init__(self, robot: Robot, camera: Camera, workspace: Workspace, initializer: PoseInitializer,
                 interactor: Interactor | None = None, settings: CollectSettings = CollectSettings(),
                 on_frame: FrameHook | None = None, models=None, tracker_factory=None, renderer=None):
        self.robot, self.camera, self.workspace = robot, camera, workspace
        self.initializer = initializer
        self.interactor = interactor
        self.settings = settings
        self.on_frame = on_frame
        self.models = dict(models if models is not None else initializer.perception.models)
        self.tracker_factory = tracker_factory or (lambda seed: PoseTracker(initializer, settings.track, seed=seed))
        self.renderer = renderer if renderer is not None else getattr(initializer, "renderer", None)
        self._verified = VerifiedPoses()  # this scene's latest verified T_base_obj per object (its fused one once fused)
        self._scene_fusion: SceneFusion | None = None
        self._ablation: BopWriter | None = None
        self._scene_start = 0.0
        self._centre = np.asarray(workspace.centre, dtype=np.float64)  # where this scene's views look
        self._views: list[ReachableView] | None = None  # the sweep's way points, planned by the first scene collect_scene runs

    def run(self, out: str | os.PathLike, objects: Sequence[str] | None = None, progress: bool = True,
            per_frame_out: str | os.PathLike | None = None) -> CollectSummary:
        """Collect ``settings.scenes`` scenes into the BOP dataset ``out`` (resuming a run that stopped there).

        ``per_frame_out``: a second BOP dataset of the same frames labelled as the loop
        before fusion labelled them (a frame where every object's own pose passed the
        gate, with those poses), written scene by scene beside ``out``: the ablation of fusion.

        Raises CollectError (one line) for settings the loop cannot run with (no
        objects, objects the networks do not know, no reachable way point); a full
        disk ends the run with the finished scenes intact.
        """
        from tqdm import tqdm

        s = self.settings
        objects = self.check_objects(objects)
        out = Path(out)
        out.mkdir(parents=True, exist_ok=True)
        views = self._plan_views()
        writer = BopWriter(out, {n: self.models[n] for n in objects}, renderer=self.renderer)
        self._ablation = BopWriter(per_frame_out, {n: self.models[n] for n in objects}, renderer=self.renderer) if per_frame_out is not None else None
        done = _recover_records(out, writer)
        summary = CollectSummary()
        for r in done:
            summary.add(r)
        finished = {r.index for r in done}
        bar = tqdm(total=s.scenes, initial=len(finished & set(range(s.scenes))), desc="collect", unit="scene", disable=not progress)
        previous = None  # the scene index this process collected last
        try:
            for index in range(s.scenes):
                if index in finished:  # a parallel run may have left gaps
                    continue
                names, fresh = s.curriculum.plan(objects, index, s.seed, summary.instances)
                fresh = fresh or previous != index - 1  # a resumed run (or one after a gap) starts from a fresh setup: the world is new
                record = self._scene(index, names, fresh, views, writer, bar)
                previous = index
                _append_log(out, record)
                summary.add(record)
                bar.update()
                bar.set_postfix(images=summary.images, instances=summary.instance_count, interventions=summary.interventions)
        finally:
            bar.close()
        return summary

    def check_objects(self, objects: Sequence[str] | None) -> list[str]:
        """The objects to collect (default: every object the networks know); CollectError for none or unknown ones."""
        objects = list(objects or self.models)
        if not objects:
            raise CollectError("no objects to collect: name some with --objects")
        unknown = [n for n in objects if n not in self.models]
        if unknown:
            raise CollectError(f"the networks do not know {', '.join(unknown)}; they know {', '.join(self.models)}")
        return objects

    def collect_scene(self, index: int, names: list[str], fresh: bool, writer: BopWriter, per_frame: BopWriter | None = None) -> SceneRecord:
        """Collect the one scene ``index`` of ``names`` into ``writer`` (and its per-frame ablation into ``per_frame``): a parallel worker's unit.

        ``fresh``: the workspace puts out a fresh setup first (else the scene is what the
        previous scene's interaction left in this cell). The caller appends the record to its run log.
        """
        from tqdm import tqdm

        if self._views is None:
            self._views = self._plan_views()
        self._ablation = per_frame
        bar = tqdm(disable=True)
        try:
            return self._scene(index, names, fresh, self._views, writer, bar)
        finally:
            bar.close()

    def _plan_views(self) -> list[ReachableView]:
        views, skipped = reachable_views(self.robot, self.settings.policy.sweep(self.workspace.centre))
        if not views:
            raise CollectError("the arm reaches none of the way points; choose a shorter view distance or other elevations")
        self._skipped_views = len(skipped)
        return views

    # -- one scene ---------------------------------------------------------------------------------

    def _scene(self, index: int, names: list[str], fresh: bool, views: list[ReachableView], writer: BopWriter, bar) -> SceneRecord:
        s = self.settings
        t_start = self._scene_start = time.perf_counter()
        times = dict.fromkeys(("initialization", "tracking", "fusion", "capture", "motion", "saving", "interaction"), 0.0)
        if fresh:
            self.workspace.clear()
            self.workspace.present(names=names, seed=s.seed * 7919 + index)
        names = self.workspace.names()
        record = SceneRecord(index=index, scene_id=None, objects=names, fresh_setup=fresh, interventions=0, initialization={}, frames=0,
                             saved_images=0, instances={}, reinitializations=0, skipped_views=self._skipped_views, times=times)
        bar.set_description(f"scene {index}: initializing {len(names)} object{'s' * (len(names) > 1)}")

        self._verified.clear()
        poses, frame = self._initialize(names, record, times)
        self._verified.remember(poses, frame.T_base_cam)
        failed = [p for p in poses if not p.accepted]
        if failed:
            record.error = "initialization failed: " + "; ".join(f"{p.name}: {p.verdict.reason}" + (" (shape passed)" * p.verdict.shape) for p in failed)
        # what has no pose yet is initialized again from the way points while the sweep goes on
        self._track(names, poses, frame, views, writer, record, times, bar)
        if self.interactor is not None and s.interaction != "none":
            t0 = time.perf_counter()
            bar.set_description(f"scene {index}: interacting")
            outcome = self.interactor.interact(self._interaction_kind(index), self._estimates(), np.random.default_rng((s.seed, index, 1)))
            record.interaction = outcome.as_record()
            times["interaction"] = time.perf_counter() - t0
        times["total"] = time.perf_counter() - t_start
        return record

    @property
    def _shape_labels(self) -> bool:
        """Whether poses that only depth confirms can become labels (through scene fusion's shape-only path)."""
        return self.settings.labels == "fused" and self.settings.fusion.shape_only

    def _interaction_kind(self, index: int) -> str:
        k = self.settings.interaction
        return k if k != "alternate" else ("grasp" if index % 2 == 0 else "push")

    def _look(self, view: ReachableView, times: dict) -> Frame:
        t0 = time.perf_counter()
        self.robot.move_to_joints(view.joints)
        t1 = time.perf_counter()
        frame = self.camera.capture()
        times["motion"] += t1 - t0
        times["capture"] += time.perf_counter() - t1
        return frame

    def _initialize(self, names: list[str], record: SceneRecord, times: dict) -> tuple[list[ObjectPose], Frame]:
        s = self.settings
        standard = reachable_views(self.robot, [s.policy.standard_view(self.workspace.centre)])[0]
        if not standard:
            raise CollectError("the arm cannot reach the standard view")
        while True:
            frame = self._look(standard[0], times)
            self._centre = np.asarray(self.workspace.centre, dtype=np.float64)
            if s.aim_at_objects:
                frame = self._aim(frame, times)
            t0 = time.perf_counter()
            poses = self.initializer(frame.rgb, frame.depth, frame.K, names, hints=self._hints(names, frame), support=table_plane(frame.T_base_cam, self._table_z))
            times["initialization"] += time.perf_counter() - t0
            record.initialization = {
                p.name: {"accepted": p.accepted, "shape": p.verdict.shape, "method": p.method, "attempts": p.attempts, "s": _num(p.verdict.similarity),
                         "e_m": _num(p.verdict.depth_error_m), "reason": p.verdict.reason, "time_s": round(p.total_time, 3)}
                for p in poses
            }
            # a pose the depth confirms while colour fails goes on as a shape-only candidate: scene fusion judges it;
            # one object to start from is enough: the sweep initializes the others from its way points
            if any(p.accepted or (self._shape_labels and p.shape_passed) for p in poses) or record.interventions >= s.max_interventions:
                return poses, frame
            # a person shuffles the table for the robot, as in the paper
            record.failed_tries.append({p.name: p.verdict.reason for p in poses if not p.accepted})
            record.interventions += 1
            self.workspace.rearrange(seed=s.seed * 7919 + record.index * 31 + record.interventions)

    def _aim(self, frame: Frame, times: dict) -> Frame:
        """Look again from the standard view of the objects' own middle (found from depth), if it is off and reachable."""
        s = self.settings
        middle = tabletop_centre(frame.depth, frame.K, frame.T_base_cam, self.workspace.centre, self.workspace.half_extent, s.tabletop)
        if middle is None or np.linalg.norm(middle[:2] - self._centre[:2]) < s.aim_min_offset_m:
            return frame
        view = reachable_views(self.robot, [s.policy.standard_view(middle)])[0]
        if not view:
            return frame
        self._centre = middle
        return self._look(view[0], times)

    def _sweep(self, views: list[ReachableView]) -> list[ReachableView]:
        """The way points around where the scene's objects are (the planned ones when those are out of reach)."""
        if not self.settings.aim_at_objects or np.allclose(self._centre, self.workspace.centre):
            return views
        aimed, _ = reachable_views(self.robot, self.settings.policy.sweep(self._centre))
        return aimed if len(aimed) >= len(views) // 2 else views

    def _track(self, names, poses, frame, views, writer: BopWriter, record: SceneRecord, times: dict, bar) -> None:
        views = self._sweep(views)
        record.skipped_views = len(self.settings.policy.sweep(self._centre)) - len(views)
        tracker = self.tracker_factory(self.settings.seed * 1009 + record.index)
        tracker.start(poses, frame.K, frame.T_base_cam)
        swept: list[tuple[Frame, TrackedFrame, np.ndarray]] = []  # frame, tracked poses, what stands on the table
        for k, view in enumerate(views):
            bar.set_description(f"scene {record.index}: way point {k + 1}/{len(views)}")
            frame = self._look(view, times)
            foreground = self._foreground(frame)
            t0 = time.perf_counter()
            tracked = tracker.update(frame.rgb, frame.depth, frame.K, frame.T_base_cam, hints=self._hints(names, frame, foreground), table_z_m=self._table_z)
            times["tracking"] += time.perf_counter() - t0
            record.frames += 1
            record.reinitializations += len(tracked.reinitialized)
            self._verified.remember(tracked.poses.values(), frame.T_base_cam)
            swept.append((frame, tracked, foreground))
        bar.set_description(f"scene {record.index}: fusing {len(swept)} views")
        t0 = time.perf_counter()
        labels = self._labels(names, swept, record, writer)
        times["fusion"] = time.perf_counter() - t0
        scene_id = writer.next_scene_id()
        if self._ablation is not None:
            t0 = time.perf_counter()
            self._write_per_frame(record.index, names, swept)
            times["saving"] += time.perf_counter() - t0
        with writer.begin_scene(scene_id) as scene:
            t0 = time.perf_counter()
            for (frame, tracked, _), (T_base_cam, labelled) in zip(swept, labels):
                if labelled:
                    scene.add_image(frame.rgb, frame.depth, frame.K, T_base_cam, labelled)
                    record.saved_images += 1
                    for n, _ in labelled:
                        record.instances[n] = record.instances.get(n, 0) + 1
                if self.on_frame is not None:
                    self.on_frame(frame, tracked, bool(labelled))
            times["saving"] += time.perf_counter() - t0
            if record.saved_images:
                record.scene_id = scene_id
                times["total"] = time.perf_counter() - self._scene_start
                scene.finish({SCENE_RECORD: _record_bytes(record)})
            else:
                scene.abort()

    def _write_per_frame(self, scene_id: int, names: list[str], swept: list[tuple[Frame, TrackedFrame, np.ndarray]]) -> None:
        """The ablation's scene ``scene_id`` (the run's scene index): the frames every object's own pose passed, with those poses.

        A scene of a run killed before its main scene was final is written again.
        """
        path = self._ablation.split_dir / scene_name(scene_id)
        if path.is_dir():  # written before the run was killed, while its main scene was not
            shutil.rmtree(path)
        with self._ablation.begin_scene(scene_id) as scene:
            for frame, tracked, _ in swept:
                if tracked.all_accepted:
                    scene.add_image(frame.rgb, frame.depth, frame.K, frame.T_base_cam, [(n, tracked.poses[n].T_cam_obj) for n in names])
            if scene.image_count:
                scene.finish()
            else:
                scene.abort()

    def _labels(self, names: list[str], swept: list[tuple[Frame, TrackedFrame, np.ndarray]], record: SceneRecord,
                writer: BopWriter) -> list[tuple[np.ndarray, list[tuple[str, np.ndarray]]]]:
        """Per swept frame: the camera pose to store and its labels, (name, T_cam_obj), empty where the frame gets none."""
        if self.settings.labels == "per_frame":
            return [(f.T_base_cam, [(n, t.poses[n].T_cam_obj) for n in names] if t.all_accepted else []) for f, t, _ in swept]
        views = [SceneView(f.depth, f.K, f.T_base_cam, {n: p.T_cam_obj for n, p in t.poses.items() if p.verdict.rank == 3},
                           {n: p.T_cam_obj for n, p in t.poses.items() if p.verdict.shape}, foreground)
                 for f, t, foreground in swept]
        result = self._fusion(writer)(views, names)
        for n, o in result.objects.items():
            record.fusion[n] = {"fused": o.fused, "shape_only": o.shape_only, "reason": o.reason, "candidates": o.candidates, "inliers": len(o.inliers),
                                "spread_deg": round(o.spread_deg, 1), "seen": o.seen, "labelled": len(o.explained) if o.fused else 0,
                                "coverage": round(o.median_coverage, 3) if o.coverage else None, "turned": o.turned}
            if o.fused:
                self._verified.set(n, o.T_base_obj)  # what the interaction plans with
        record.fusion["_times"] = {k: round(v, 3) for k, v in result.times.items()}
        return [(result.T_base_cams[v], result.labels(v)) for v in range(len(views))]

    def _fusion(self, writer: BopWriter) -> SceneFusion:
        if self._scene_fusion is None:
            verifier = getattr(self.initializer, "verifier", None)  # a PoseInitializer's, or none (tests' stand-ins)
            sdf = verifier.sdf if verifier is not None else (lambda name: cached_sdf(self.models[name]))
            self._scene_fusion = SceneFusion(self.models, sdf, self.renderer or writer.renderer(), self.settings.fusion, table_z_m=float(self.workspace.centre[2]),
                                             foreground_height_m=self.settings.tabletop.min_height_m)
        return self._scene_fusion

    @property
    def _table_z(self) -> float:
        """The table top's height in the base frame (the Workspace's centre): no object sinks below it."""
        return float(self.workspace.centre[2])

    def _foreground(self, frame: Frame) -> np.ndarray:
        """(H, W) bool: what stands on the table in this frame (from depth, the table plane and forward kinematics), for fusion's silhouettes."""
        return above_table(frame.depth, frame.K, frame.T_base_cam, self.workspace.centre, self.workspace.half_extent, self.settings.tabletop)

    def _hints(self, names: list[str], frame: Frame, foreground: np.ndarray | None = None) -> dict[str, np.ndarray] | None:
        """With one object on the table, what stands on the table is that object: its pixels, for where segmentation finds nothing.

        ``foreground``: the frame's :meth:`_foreground`, where already computed.
        """
        if len(names) != 1 or not self.settings.single_object_hints:
            return None
        return {names[0]: self._foreground(frame) if foreground is None else foreground}

    def _estimates(self) -> dict[str, np.ndarray | None]:
        """Each object's latest verified pose in the base frame (None where it has none this scene): what the interaction may use."""
        return {n: self._verified.get(n) for n in self.workspace.names()}


def _num(x: float) -> float | None:
    return None if x is None or not np.isfinite(x) else round(float(x), 4)


