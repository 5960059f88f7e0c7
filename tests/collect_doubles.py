"""Test doubles for the collection loop: initialization and tracking that read the world's oracle.

Tests only. They stand in for the networks so that the loop's own mechanics
(curriculum, interventions, saving, resuming, the run log) are tested fast and
exactly; the real estimation is tested in test_estimation.py and measured by
benchmarks/bench_collection.py. Run as a script, this module is the collection
run that test_collect.py kills mid-scene.
"""

from __future__ import annotations

import os
import signal
import sys
import time
from contextlib import contextmanager
from dataclasses import dataclass
from pathlib import Path

from selfpose.collect.loop import Collector, CollectSettings, Curriculum
from selfpose.collect.parallel import WorkerCell
from selfpose.collect.waypoints import ViewPolicy
from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.fusion import FusionSettings
from selfpose.estimation.initialization import ObjectPose
from selfpose.estimation.tracking import Track, TrackedFrame
from selfpose.world.config import WorldConfig, noiseless

SMALL_POLICY = ViewPolicy(elevations_deg=(55.0, 70.0), azimuth_range_deg=(160.0, 200.0), frame_step_deg=20.0)


def small_world_config(seed: int = 0) -> WorldConfig:
    return noiseless(WorldConfig(seed=seed)).with_resolution(160, 120)


def _truth(world, names):
    """The oracle's current T_cam_obj per name (the arm stands still while a frame is taken)."""
    by_name = {o.name: o.instance_id for o in world.oracle.objects()}
    return {n: world.oracle.T_cam_obj(by_name[n]) for n in names if n in by_name}


SHAPE_ONLY = Verdict(False, 0.2, 0.002, 100, "similarity 0.20 < 0.5", shape=True)  # colour fails, depth confirms


class OracleInitializer:
    """Initialization that returns the true poses, except for the names in ``fail`` (which fail ``fail_times`` times);
    ``shape_only`` names get their true pose with a verdict whose colour failed and shape passed (a product update)."""

    def __init__(self, world, fail: tuple[str, ...] = (), fail_times: int = 10**9, shape_only: tuple[str, ...] = ()):
        self.world = world
        self.fail = set(fail)
        self.fail_times = fail_times
        self.shape_only = set(shape_only)
        self.calls = 0

    def __call__(self, rgb, depth, K, names, hints=None, settings=None, support=None):
        self.calls += 1
        truth = _truth(self.world, names)
        out = []
        for n in names:
            if n in self.fail and self.calls <= self.fail_times:
                out.append(ObjectPose(n, None, Verdict.failed("told to fail"), attempts=1, method="detection"))
            elif n in self.shape_only:
                out.append(ObjectPose(n, truth[n], SHAPE_ONLY, attempts=2, method="global"))
            else:
                out.append(ObjectPose(n, truth[n], Verdict(True, 1.0, 0.0, 100, shape=True), attempts=1, method="detection"))
        return out


class OracleTracker:
    """Tracking that reports the true poses of every frame, each accepted; ``fail`` objects fail every other frame, 5 cm off;
    ``shape_only`` objects come with shape-only verdicts (colour failed, depth confirmed). An object started without
    a pose is lost until ``initializer`` (called each frame for the lost ones, as the tracker re-initializes) finds it."""

    def __init__(self, world, fail: tuple[str, ...] = (), shape_only: tuple[str, ...] = (), initializer=None):
        self.world = world
        self.fail = set(fail)
        self.shape_only = set(shape_only)
        self.initializer = initializer
        self.tracks: dict[str, Track] = {}
        self.updates = 0

    def start(self, poses, K, T_base_cam):
        self.tracks = {p.name: Track(p.name, None, p) for p in poses}

    def update(self, rgb, depth, K, T_base_cam, hints=None, table_z_m=None):
        truth = _truth(self.world, self.tracks)
        self.updates += 1
        lost = [n for n, tr in self.tracks.items() if tr.pose.T_cam_obj is None]
        found = {p.name for p in self.initializer(rgb, depth, K, lost) if p.T_cam_obj is not None} if lost and self.initializer else set(lost)
        poses = {n: ObjectPose(n, truth[n], SHAPE_ONLY if n in self.shape_only else Verdict(True, 1.0, 0.0, 100, shape=True), method="detection")
                 if n not in lost or n in found else ObjectPose(n, None, Verdict.failed("lost"), method="detection") for n in self.tracks}
        for n in self.fail & set(poses):
            if self.updates % 2 == 0:
                off = truth[n].copy()
                off[:3, 3] += (0.05, 0.0, 0.0)
                poses[n] = ObjectPose(n, off, Verdict(False, 0.2, 0.03, 10, "depth error 30 mm > 10 mm"), method="detection")
        for n, p in poses.items():
            self.tracks[n].pose = p
        return TrackedFrame(poses=poses)


def oracle_collector(world, settings: CollectSettings, renderer=None, fail=(), fail_times=10**9, on_frame=None, track_fail=(), shape_only=()) -> Collector:
    from selfpose.objects.catalog import Catalog

    catalog = Catalog()
    models = {n: catalog.get(n) for n in ("foam_brick", "tomato_soup_can")}
    initializer = OracleInitializer(world, fail, fail_times, shape_only)
    return Collector(world.robot, world.camera, world.workspace, initializer, None, settings, on_frame=on_frame, models=models,
                     tracker_factory=lambda seed: OracleTracker(world, track_fail, shape_only, initializer), renderer=renderer)


def settings(scenes: int) -> CollectSettings:
    # the small sweep spans 40° of azimuth at two elevations, at 160 × 120: fusion asks its agreeing views to span 5°, not the
    # 15° of a full sweep, and counts an object as seen from 20 visible pixels (80 at 640 × 480)
    return CollectSettings(scenes=scenes, curriculum=Curriculum(single_object_scenes=1, interactions_per_setup=0), policy=SMALL_POLICY, interaction="none",
                           fusion=FusionSettings(min_spread_deg=5.0, min_visible_px=20))


class PausingTracker(OracleTracker):
    """The oracle tracker, which marks ``marker`` and sleeps at frame ``frame`` of the ``scene``-th scene it tracks (where a test kills the run)."""

    def __init__(self, world, marker: Path, scene: int, frame: int = 1):
        super().__init__(world)
        self.marker, self.scene, self.frame = marker, scene, frame
        self.scenes, self.frames = -1, 0

    def start(self, poses, K, T_base_cam):
        super().start(poses, K, T_base_cam)
        self.scenes, self.frames = self.scenes + 1, 0

    def update(self, rgb, depth, K, T_base_cam, hints=None, table_z_m=None):
        self.frames += 1
        if self.scenes == self.scene and self.frames == self.frame:
            self.marker.touch()
            time.sleep(120)
        return super().update(rgb, depth, K, T_base_cam, hints, table_z_m)


class PausingInteractor:
    """An interaction that marks ``marker`` and sleeps: the run is killed after a scene's last frame, before its record reaches the log."""

    def __init__(self, marker: Path):
        self.marker = marker

    def interact(self, kind, estimates, rng):
        self.marker.touch()
        time.sleep(120)
        raise AssertionError("the test should have killed this run")


class PausingWhileWriting:
    """A frame hook that marks ``marker`` and sleeps once a scene after the first is being written (its folder still partial)."""

    def __init__(self, split: Path, marker: Path):
        self.split, self.marker = split, marker

    def __call__(self, frame, tracked, saved):
        if (self.split / "000000").is_dir() and any(p.name.endswith(".partial") for p in self.split.iterdir()):
            self.marker.touch()
            time.sleep(120)


class KillingTracker(OracleTracker):
    """The oracle tracker, which kills its own process (SIGKILL, for real) at the first frame of scene ``scene``, once: ``marker`` records the pid it killed."""

    def __init__(self, world, marker: Path, scene: int, initializer=None):
        super().__init__(world, initializer=initializer)
        self.marker, self.scene, self.index = marker, scene, -1

    def update(self, rgb, depth, K, T_base_cam, hints=None, table_z_m=None):
        if self.index == self.scene and not self.marker.exists():
            self.marker.write_text(str(os.getpid()))
            os.kill(os.getpid(), signal.SIGKILL)
        return super().update(rgb, depth, K, T_base_cam, hints, table_z_m)


class SlowTracker(OracleTracker):
    """The oracle tracker, which sleeps ``seconds`` at the first frame of scene ``scene`` (so that later scenes finish first)."""

    def __init__(self, world, scene: int, seconds: float, initializer=None):
        super().__init__(world, initializer=initializer)
        self.scene, self.seconds, self.index, self.slept = scene, seconds, -1, False

    def update(self, rgb, depth, K, T_base_cam, hints=None, table_z_m=None):
        if self.index == self.scene and not self.slept:
            self.slept = True
            time.sleep(self.seconds)
        return super().update(rgb, depth, K, T_base_cam, hints, table_z_m)


@dataclass(frozen=True)
class OracleCell:
    """A parallel worker's cell with the oracle-backed collector (picklable: Ray workers open it); ``kill_scene``: that scene's worker kills itself once."""

    scenes: int
    cache: str | None = None
    kill_scene: int | None = None
    marker: str | None = None
    truth: bool = False  # record the truth of each labelled frame into the scene's staging folder, as the main job's cells do
    slow_scene: int | None = None  # that scene sleeps 5 s at its first frame: the scenes after it finish first

    @contextmanager
    def __call__(self, worker: int):
        from selfpose.world.factory import make_world

        with make_world(small_world_config(), cache_dir=self.cache) as world:
            collector = oracle_collector(world, settings(self.scenes))
            if self.kill_scene is not None:
                initializer = collector.initializer

                def tracker(seed: int) -> KillingTracker:  # the run's seed is 0: a scene's tracker seed is its index
                    t = KillingTracker(world, Path(self.marker), self.kill_scene, initializer)
                    t.index = seed
                    return t

                collector.tracker_factory = tracker
            if self.slow_scene is not None:
                initializer = collector.initializer

                def slow(seed: int) -> SlowTracker:
                    t = SlowTracker(world, self.slow_scene, 5.0, initializer)
                    t.index = seed
                    return t

                collector.tracker_factory = slow
            staging: list[Path | None] = [None]
            if self.truth:
                from selfpose.evaluate.job import TruthRecordingCell

                collector.on_frame = TruthRecordingCell.frame_hook(self, world, lambda: staging[0])
            yield WorkerCell(collector, begin_scene=lambda folder: staging.__setitem__(0, folder))


if __name__ == "__main__":  # the run test_collect.py kills: python collect_doubles.py OUT SCENES [sweep|interaction|writing MARKER]
    from dataclasses import replace

    from selfpose.world.factory import make_world

    out, scenes = sys.argv[1], int(sys.argv[2])
    with make_world(small_world_config()) as world:
        collector = oracle_collector(world, settings(scenes))
        if len(sys.argv) > 3:
            pause, marker = sys.argv[3], Path(sys.argv[4])
            tracker = PausingTracker(world, marker, scene=1)
            if pause == "sweep":
                collector.tracker_factory = lambda seed: tracker
            elif pause == "writing":
                collector.on_frame = PausingWhileWriting(Path(out) / "train", marker)
            else:
                collector.interactor = PausingInteractor(marker)
                collector.settings = replace(collector.settings, interaction="push")
        collector.run(out, ["foam_brick", "tomato_soup_can"], progress=False)
