"""Tracking 5 objects over one sweep, before and after, on the same frames: rate, time per stage, ADD-S drift.

    .venv/bin/python benchmarks/bench_tracking.py --frames 24 --json out/bench_tracking.json

The quick profile's five objects stand in one scene; the camera takes the first
``--frames`` way points of the collection sweep; every variant tracks the same
frames from the true poses of the first (the oracle is read only to start and to
score); with ``--start-turn-deg`` each object starts turned by that angle about a
random axis instead, a wrong pose taken as verified (what the challenge is for). Variants:

- ``filter_every_frame``: the tracker before (the filter steps for every object on
  every frame; its pose and the carried verified one are both refined and gated);
- ``carried_first``: as collection tracks now (the carried poses checked first; the
  filter only for objects whose carried pose fails, and every 4th frame in a row to
  challenge a passing one, where a probe of one particle at the carried pose finds its
  rotation more than 15° away);
- ``carried_first_full_challenge``: every challenge steps the filter (no probe), as before the probe;
- ``carried_first_unchallenged``: the same without the challenge;
- ``carried_first_two_rounds``: the carried poses refined in two rounds, as a fresh pose is (default: one);
- ``carried_first_full_refinement``: the carried poses refined on up to 3000 points to a step of 1e-6, as a fresh pose
  is (default: 1000 points, 1e-5);
- ``carried_first_shape_unheld``: a pose the shape check alone passed does not hold its object (the filter
  steps for it every frame, and it counts as a failure toward re-initialization), as before ``shape_holds``;
- ``fk_only``: forward kinematics alone (no image), the drift floor.

Before the variants a throwaway tracker of the first one tracks the first ``--warmup-frames``
frames (default 8), so that no variant is charged what a process pays once and collection
pays over its first few of hundreds of frames. Per variant: median seconds per update and its
rate, the mean, the seconds of every update, the median and mean time per stage, how
often each object's filter stepped, the share of object-frames that passed, and ADD-S
against the truth (median, per frame, share over 2 cm, share over 2 cm that the gate passed).
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np

from selfpose.collect.waypoints import DEFAULT_POLICY, reachable_views
from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.initialization import InitSettings, ObjectPose, PoseInitializer
from selfpose.estimation.tracking import PoseTracker, TrackSettings
from selfpose.evaluate.estimation import match_truth
from selfpose.geometry import make_transform
from selfpose.machine import describe
from selfpose.objects.catalog import Catalog
from selfpose.render.renderer import Renderer
from selfpose.rotations import axis_angle
from selfpose.train.perception import load_perception
from selfpose.train.profiles import get_profile
from selfpose.world.config import WorldConfig
from selfpose.world.factory import make_world

VARIANTS = {
    "filter_every_frame": TrackSettings(carried_first=False),
    "carried_first": TrackSettings(),
    "carried_first_unchallenged": TrackSettings(challenge_every=0),
    "carried_first_full_challenge": TrackSettings(challenge_probe_deg=None),
    "carried_first_two_rounds": TrackSettings(carried_refine_rounds=None),
    "carried_first_shape_unheld": TrackSettings(shape_holds=False),
    "carried_first_full_refinement": TrackSettings(carried_refine_points=None, carried_refine_tolerance=None),
    "fk_only": TrackSettings(filter_step=False, verify=False),
}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=24, help="way points tracked after the first")
    ap.add_argument("--seed", type=int, default=500)
    ap.add_argument("--variants", nargs="+", default=list(VARIANTS), choices=list(VARIANTS))
    ap.add_argument("--start-turn-deg", type=float, default=0.0,
                    help="start every object turned by this angle about a random axis (a wrong pose taken as verified: what the challenge is for)")
    ap.add_argument("--warmup-frames", type=int, default=8, help="frames a throwaway tracker of the first variant tracks before any is timed (0: none)")
    ap.add_argument("--json", help="write the figures to this file too")
    args = ap.parse_args()
    print(f"machine: {describe()}")
    catalog = Catalog()
    results: dict = {"frames": args.frames, "warmup_frames": args.warmup_frames}
    with Renderer() as renderer:
        perception = load_perception(get_profile("quick"), catalog, renderer=renderer)
        names = list(perception.classes)
        with make_world(WorldConfig(seed=args.seed), catalog) as world, PoseInitializer(perception, InitSettings(), renderer=renderer) as init:
            world.workspace.present(names=names, seed=args.seed)
            views, _ = reachable_views(world.robot, DEFAULT_POLICY.sweep(world.workspace.centre))
            frames = []
            for v in views[: args.frames + 1]:
                world.robot.move_to_joints(v.joints)
                f = world.camera.capture()
                frames.append((f, world.oracle.truth(f)))
            f0, truth0 = frames[0]
            by_name = {m: i for i, m in truth0.names.items()}
            turns = np.random.default_rng(args.seed).normal(size=(len(names), 3))
            turns *= np.radians(args.start_turn_deg) / np.linalg.norm(turns, axis=1, keepdims=True)
            turned = [make_transform(axis_angle(w, float(np.linalg.norm(w))) if args.start_turn_deg else np.eye(3), np.zeros(3)) for w in turns]
            start = [ObjectPose(n, truth0.T_cam_obj[by_name[n]] @ T, Verdict(True, 1.0, 0.0, 1, shape=True), method="truth") for n, T in zip(names, turned)]
            table_z = float(world.workspace.centre[2])
            # a throwaway tracker first: what a process pays once (the networks' first calls at each input size, the
            # meshes' upload, the SDFs' loading), collection pays over its first frames of hundreds; here the first
            # variant's first frame took 1.4 s with it (segmentation 1.27 s) and its first challenge 0.39 s
            if args.warmup_frames:
                warm = PoseTracker(init, VARIANTS[args.variants[0]], seed=2)
                warm.start(start, f0.K, f0.T_base_cam)
                for f, _ in frames[1 : args.warmup_frames + 1]:
                    warm.update(f.rgb, f.depth, f.K, f.T_base_cam, table_z_m=table_z)
            for label in args.variants:
                settings = VARIANTS[label]
                tracker = PoseTracker(init, settings, seed=1)
                tracker.start(start, f0.K, f0.T_base_cam)
                times, stages, errs, accepted, stepped, switched, passed = [], [], [], [], [], 0, []
                for f, truth in frames[1:]:
                    t0 = time.perf_counter()
                    r = tracker.update(f.rgb, f.depth, f.K, f.T_base_cam, table_z_m=table_z)
                    times.append(time.perf_counter() - t0)
                    stages.append(r.times)
                    accepted.append(np.mean([p.accepted for p in r.poses.values()]))
                    passed.append([r.poses[n].accepted for n in names])  # columns in the objects' order (r.poses is in the order they were decided)
                    stepped.append(np.mean([p.T_filter is not None for p in r.poses.values()]))
                    switched += sum(p.T_filter is not None and p.accepted and n not in r.carried for n, p in r.poses.items())
                    errs.append([match_truth(n, p.T_cam_obj, truth.T_cam_obj, truth.names, perception.models[n])[1].add_s_m if p.T_cam_obj is not None else np.inf
                                 for n, p in ((n, r.poses[n]) for n in names)])
                errs = np.array(errs)
                median = float(np.median(times))
                results[label] = {
                    "update_s_median": round(median, 3), "hz": round(1 / median, 2), "update_s_mean": round(float(np.mean(times)), 3),
                    "stages_s_median": {k: round(float(np.median([t[k] for t in stages])), 3) for k in stages[0]},
                    "stages_s_mean": {k: round(float(np.mean([t[k] for t in stages])), 3) for k in stages[0]},
                    "update_s_per_frame": [round(t, 3) for t in times],
                    "filter_stepped": round(float(np.mean(stepped)), 3),
                    "filter_pose_taken": switched,
                    "probes": len(tracker.probe_angles),
                    "probe_deg_max": round(max((a for _, a in tracker.probe_angles), default=0.0), 1),
                    "accepted": round(float(np.mean(accepted)), 3) if settings.verify else None,
                    "add_s_median_mm": round(float(np.median(errs)) * 1000, 2),
                    "add_s_median_mm_per_frame": [round(float(x) * 1000, 2) for x in np.median(errs, axis=1)],
                    "over_2cm": round(float((errs > 0.02).mean()), 3),
                    "over_2cm_per_object": {n: round(float((errs[:, i] > 0.02).mean()), 3) for i, n in enumerate(names)},
                    "passed_over_2cm": round(float(((errs > 0.02) & np.array(passed)).mean()), 3),  # a wrong pose the gate passed
                }
                print(label, json.dumps(results[label]), flush=True)
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
