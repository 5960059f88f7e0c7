"""The self-labelling loop measured against the world's truth: label accuracy, yield, tracking speed and drift, interaction.

    .venv/bin/python benchmarks/bench_collection.py --scenes 12 --out out/bench_collection

Parts (each can be skipped):

- collection: ``--scenes`` scenes of the quick profile's objects with the
  curriculum and interactions; every saved instance is scored against the
  oracle (ADD-S of the label, IoU of the saved visible mask with the true one),
  beside the labels judging each frame alone would have saved on the same
  frames (every object's tracked pose where all passed the gate); why fusion
  refused objects, and its cost;
  yield per hour of wall time on this machine; interaction outcomes and
  interventions from the run log; per object, verified instances and how
  their scenes were initialized (detection or global);
- tracking speed: one tracker update with 5 objects × 100 particles, with and
  without verification (render, SDF refinement, gate);
- drift: a sweep tracked from true poses by forward kinematics alone, with
  the filter step alone (no verification, no refinement), and as collection
  tracks (refinement, the gate, the carried verified pose competing), also
  without the carried pose (the tracker before it) and without refinement.

The pipeline never sees the truth: the oracle is read only in the frame hook.
"""

from __future__ import annotations

import argparse
import json
import shutil
import time
from collections import Counter, defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

from selfpose.collect.interaction import Interactor
from selfpose.collect.loop import Collector, CollectSettings, Curriculum, read_run_log
from selfpose.collect.waypoints import DEFAULT_POLICY, reachable_views
from selfpose.data.bop import dataset_scenes, object_names, read_mask, read_scene_gt
from selfpose.estimation.evaluation import Verdict
from selfpose.estimation.initialization import InitSettings, ObjectPose, PoseInitializer
from selfpose.estimation.tracking import PoseTracker, TrackSettings
from selfpose.evaluate.estimation import match_truth
from selfpose.machine import describe
from selfpose.objects.catalog import Catalog
from selfpose.precision import cpu_has_bf16
from selfpose.render.renderer import Renderer
from selfpose.train.perception import load_perception
from selfpose.train.profiles import get_profile
from selfpose.world.config import WorldConfig
from selfpose.world.factory import make_world


def percent(x: float) -> str:
    return f"{100 * x:.1f}%"


def collection(args, perception, catalog, renderer) -> dict:
    out = Path(args.out)
    if out.exists() and not args.resume:
        shutil.rmtree(out)
    saved_truth: list[tuple[list[str], object]] = []  # per saved image, in order: (names, truth)
    tracked_errors: list[float] = []
    per_frame = defaultdict(list)  # the labels the loop before fusion saved: every object's own pose, in frames where all passed

    with make_world(WorldConfig(seed=args.seed), catalog) as world, PoseInitializer(perception, InitSettings(), renderer=renderer) as init:
        def on_frame(frame, tracked, saved):
            truth = world.oracle.truth(frame)
            for n, p in tracked.poses.items():
                if p.T_cam_obj is not None:
                    tracked_errors.append(match_truth(n, p.T_cam_obj, truth.T_cam_obj, truth.names, perception.models[n])[1].add_s_m)
            if tracked.all_accepted:
                for n, p in tracked.poses.items():
                    per_frame[n].append(match_truth(n, p.T_cam_obj, truth.T_cam_obj, truth.names, perception.models[n])[1].add_s_m)
            if saved:
                saved_truth.append((list(tracked.poses), truth))

        settings = CollectSettings(scenes=args.scenes, curriculum=Curriculum(), interaction=args.interaction, seed=args.seed,
                                   policy=replace(DEFAULT_POLICY, frame_step_deg=args.frame_step), labels=args.labels)
        interactor = Interactor(world.robot, world.camera, world.workspace, perception.models) if args.interaction != "none" else None
        t0 = time.perf_counter()
        summary = Collector(world.robot, world.camera, world.workspace, init, interactor, settings, on_frame=on_frame).run(out, list(perception.classes))
        wall = time.perf_counter() - t0

    # score every saved label against the truth of its frame
    errors, ious, per_object = [], [], defaultdict(list)
    k = 0
    names_by_id = object_names(out)
    for scene in dataset_scenes(out):
        gt = read_scene_gt(scene)
        for image_id in sorted(gt):
            _, truth = saved_truth[k]
            k += 1
            for i, label in enumerate(gt[image_id]):
                name = names_by_id[label["obj_id"]]
                inst, e = match_truth(name, label["T_cam_obj"], truth.T_cam_obj, truth.names, perception.models[name])
                errors.append(e.add_s_m)
                per_object[name].append(e.add_s_m)
                if inst is not None:
                    saved = read_mask(scene, image_id, i, visible=True)
                    true = truth.mask(inst)
                    union = (saved | true).sum()
                    ious.append(float((saved & true).sum() / union) if union else 1.0)
    errors = np.array(errors)
    records = read_run_log(out)
    inter = [r.interaction for r in records if r.interaction]
    methods = defaultdict(Counter)
    for r in records:
        for n, c in r.instances.items():
            methods[n][r.initialization.get(n, {}).get("method", "?")] += c
    result = {
        "scenes": summary.scenes, "images": summary.images, "instances": summary.instance_count, "frames": summary.frames,
        "interventions": summary.interventions, "wall_s": round(wall, 1),
        "images_per_hour": round(summary.images / wall * 3600, 1), "instances_per_hour": round(summary.instance_count / wall * 3600, 1),
        "saved_share_of_frames": round(summary.images / max(summary.frames, 1), 3),
        "label_add_s_median_mm": round(float(np.median(errors)) * 1000, 2) if len(errors) else None,
        "label_add_s_p95_mm": round(float(np.percentile(errors, 95)) * 1000, 2) if len(errors) else None,
        "label_under_1cm": round(float((errors < 0.01).mean()), 4) if len(errors) else None,
        "label_over_2cm": round(float((errors > 0.02).mean()), 4) if len(errors) else None,
        "mask_iou_median": round(float(np.median(ious)), 3) if ious else None,
        "mask_iou_mean": round(float(np.mean(ious)), 3) if ious else None,
        "tracked_add_s_median_mm": round(float(np.median(tracked_errors)) * 1000, 2) if tracked_errors else None,
        "per_object": {n: {"instances": len(v), "add_s_median_mm": round(float(np.median(v)) * 1000, 2),
                           "add_s_p95_mm": round(float(np.percentile(v, 95)) * 1000, 2), "under_1cm": round(float((np.array(v) < 0.01).mean()), 3),
                           "over_2cm": round(float((np.array(v) > 0.02).mean()), 3), "by_initialization": dict(methods[n])}
                       for n, v in sorted(per_object.items())},
        "objects_without_labels": sorted(set(perception.classes) - set(per_object)),
        "per_frame_labels": _label_figures(per_frame),  # what the loop would have saved judging each frame alone
        "fusion": {"refused": dict(Counter(f"{n}: {v['reason'].split(':')[0].split('(')[0].strip()}" for r in records for n, v in r.fusion.items()
                                           if not n.startswith("_") and not v["fused"])),
                   "s_per_scene_median": round(float(np.median([r.times.get("fusion", 0.0) for r in records if r.frames])), 3) if records else None,
                   "share_of_collection": round(sum(r.times.get("fusion", 0.0) for r in records) / max(sum(r.times.get("total", 0.0) for r in records), 1e-9), 4)},
        "interactions": {
            kind: {"tries": sum(1 for i in inter if i["kind"] == kind),
                   "success": sum(1 for i in inter if i["kind"] == kind and i["success"]),
                   "changed": sum(1 for i in inter if i["kind"] == kind and i["changed"]),
                   "reasons": dict(Counter(i["reason"] for i in inter if i["kind"] == kind))}
            for kind in ("grasp", "push")
        },
        "grasp_fallbacks_to_push": dict(Counter(i.get("grasp_failed") for i in inter if i.get("grasp_failed"))),
        "plan_s_median": round(float(np.median([i["plan_s"] for i in inter if i.get("plan_s")])), 3) if any(i.get("plan_s") for i in inter) else None,
        "interventions_per_100_scenes": round(100 * summary.interventions / max(summary.scenes, 1), 1),
        "time_shares": {k: round(sum(r.times.get(k, 0.0) for r in records), 1) for k in ("initialization", "tracking", "fusion", "capture", "motion", "saving", "interaction", "total")},
    }
    return result


def _label_figures(errors_by_object: dict[str, list[float]]) -> dict:
    """Label accuracy (ADD-S against the truth) of labels given per object: all of them and per object."""
    every = np.array([e for v in errors_by_object.values() for e in v])
    if not len(every):
        return {}

    def figures(v):
        v = np.asarray(v)
        return {"instances": len(v), "add_s_median_mm": round(float(np.median(v)) * 1000, 2), "under_1cm": round(float((v < 0.01).mean()), 4),
                "over_2cm": round(float((v > 0.02).mean()), 4)}

    return {**figures(every), "per_object": {n: figures(v) for n, v in sorted(errors_by_object.items())}}


def _true_start(world, perception, names, frame) -> list[ObjectPose]:
    truth = world.oracle.truth(frame)
    poses = []
    for n in names:
        inst = next(i for i, m in truth.names.items() if m == n)
        poses.append(ObjectPose(n, truth.T_cam_obj[inst], Verdict(True, 1.0, 0.0, 1), method="truth"))
    return poses


def tracking(args, perception, catalog, renderer) -> dict:
    """Speed of one update (5 objects × 100 particles) and drift over a sweep, FK alone vs the filter."""
    names = list(perception.classes)
    out = {}
    with make_world(WorldConfig(seed=args.seed + 500), catalog) as world, PoseInitializer(perception, InitSettings(), renderer=renderer) as init:
        world.workspace.present(names=names, seed=args.seed + 500)
        views, _ = reachable_views(world.robot, DEFAULT_POLICY.sweep(world.workspace.centre))
        views = views[: args.drift_frames + 1]
        frames = []
        for v in views:
            world.robot.move_to_joints(v.joints)
            f = world.camera.capture()
            frames.append((f, world.oracle.truth(f)))
        start = _true_start(world, perception, names, frames[0][0])
        gate_only = PoseInitializer(perception, InitSettings(refinement=False), renderer=renderer)
        extra = [gate_only]
        variants = [("fk_only", init, TrackSettings(filter_step=False, verify=False)),
                    ("filter", init, TrackSettings(verify=False, follow_refinement=False)),
                    ("filter_verified_uncarried", init, TrackSettings(carry_verified=False)),  # the tracker before the carried pose competed
                    ("filter_gated_carried", gate_only, TrackSettings()),  # no SDF refinement: the gate alone picks
                    ("filter_verified_carried", init, TrackSettings())]  # the default: what collection runs
        if cpu_has_bf16():  # the RoIs are encoded in bfloat16 here by default: the same in float32
            base = InitSettings()
            fp32 = PoseInitializer(perception, replace(base, filter=replace(base.filter, encoder_precision="fp32")), renderer=renderer)
            extra.append(fp32)
            variants += [("filter_fp32", fp32, TrackSettings(verify=False, follow_refinement=False)),
                         ("filter_verified_carried_fp32", fp32, TrackSettings())]
        for label, initializer, settings in variants:
            tracker = PoseTracker(initializer, settings, seed=1)
            tracker.start(start, frames[0][0].K, frames[0][0].T_base_cam)
            errs, times, stages, carried, accepted = [], [], [], [], []
            for f, truth in frames[1:]:
                t0 = time.perf_counter()
                r = tracker.update(f.rgb, f.depth, f.K, f.T_base_cam)
                times.append(time.perf_counter() - t0)
                stages.append(r.times)
                carried.append(len(r.carried) / len(names))
                accepted.append(np.mean([p.accepted for p in r.poses.values()]))
                errs.append([match_truth(n, p.T_cam_obj, truth.T_cam_obj, truth.names, perception.models[n])[1].add_s_m for n, p in r.poses.items()])
            errs = np.array(errs)
            out[label] = {
                "update_s_median": round(float(np.median(times)), 3), "hz": round(1 / float(np.median(times)), 2),
                "stages_s_median": {k: round(float(np.median([t[k] for t in stages])), 3) for k in stages[0]},
                "add_s_median_mm_per_frame": [round(float(x) * 1000, 1) for x in np.median(errs, axis=1)],
                "add_s_median_mm": round(float(np.median(errs)) * 1000, 2), "add_s_last_frame_median_mm": round(float(np.median(errs[-1])) * 1000, 2),
                "over_2cm": round(float((errs > 0.02).mean()), 3),
                "over_2cm_per_object": {n: round(float((errs[:, i] > 0.02).mean()), 3) for i, n in enumerate(names)},
                "accepted": round(float(np.mean(accepted)), 3) if settings.verify else None,
                "carried_won": round(float(np.mean(carried)), 3) if settings.verify else None,
            }
        for initializer in extra:
            initializer.close()
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=12)
    ap.add_argument("--out", default="out/bench_collection")
    ap.add_argument("--interaction", default="alternate")
    ap.add_argument("--frame-step", type=float, default=DEFAULT_POLICY.frame_step_deg)
    ap.add_argument("--drift-frames", type=int, default=12)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--labels", default="fused", choices=["fused", "per_frame"], help="the collection's labels: scene fusion or each frame alone")
    ap.add_argument("--resume", action="store_true", help="keep --out and resume the collection in it")
    ap.add_argument("--no-collection", action="store_true")
    ap.add_argument("--no-tracking", action="store_true")
    ap.add_argument("--json", help="write the figures to this file too")
    args = ap.parse_args()
    print(f"machine: {describe()}")
    catalog = Catalog()
    results = {}
    with Renderer() as renderer:
        perception = load_perception(get_profile("quick"), catalog, renderer=renderer)
        if not args.no_tracking:
            results["tracking"] = tracking(args, perception, catalog, renderer)
            print(json.dumps(results["tracking"], indent=1))
        if not args.no_collection:
            results["collection"] = collection(args, perception, catalog, renderer)
            print(json.dumps(results["collection"], indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
