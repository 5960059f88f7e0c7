"""Perception benchmark: train a profile's networks (or reuse them) and score them against ground truth.

Prints, for synthetic test scenes never seen in training and for snapshots of
the simulated world (whose appearance differs):

- mean per-pixel F1 over objects, and per object;
- detection: share of objects at least 30% visible found with a centre error under 10 px (640×480 pixels);
- rotation retrieval: share of RoIs (cut at the true centre and depth, masked by the
  segmentation network's mask of the object when the auto-encoders take masked RoIs) whose
  best codebook entry is within 15° of the truth, symmetry-aware; and, as a diagnostic, the
  same with the true mask (what a perfect segmentation would give).

Before training it times two fixed workloads (a batch of synthetic scenes, a
segmentation network step) as a reference of the host's speed.

Usage: python benchmarks/bench_perception.py [--profile quick] [--scenes 400] [--snapshots 48] [--json out/perception.json]
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import replace
from pathlib import Path

import numpy as np

from selfpose.evaluate.perception import DetectionScore, GroundTruthObject, RetrievalScore, SegmentationScore
from selfpose.evaluate.pose_error import rotation_error
from selfpose.objects.catalog import Catalog
from selfpose.perception.codebook import encode_images
from selfpose.perception.detector import ObjectDetector
from selfpose.perception.models import PerceptionModels
from selfpose.perception.roi import pose_from_roi
from selfpose.train.perception import profile_models, train_perception
from selfpose.train.profiles import get_profile


class Scores:
    def __init__(self, classes):
        self.seg = SegmentationScore(classes)
        self.det = DetectionScore(max_error_px=10.0, min_visible=0.3)
        self.rot = {c: RetrievalScore(15.0) for c in classes}
        self.rot_true_mask = RetrievalScore(15.0)

    def summary(self) -> dict:
        per_rot = {c: s.rate for c, s in self.rot.items() if s.errors_deg}
        all_err = [e for s in self.rot.values() for e in s.errors_deg]
        return {
            "mean_f1": self.seg.mean_f1(),
            "f1": self.seg.f1(),
            "detection_rate": self.det.rate,
            "detection_objects": self.det.total,
            "median_centre_error_px": float(np.median(self.det.errors)) if self.det.errors else float("nan"),
            "rotation_within_15deg": float(np.mean(np.asarray(all_err) < 15.0)) if all_err else float("nan"),
            "rotation_rois": len(all_err),
            "rotation_within_15deg_true_mask": self.rot_true_mask.rate,
            "rotation_per_object": per_rot,
        }


def score_frame(scores: Scores, perception: PerceptionModels, detector: ObjectDetector, rgb, depth, K, truth_labels, truth_objects):
    """truth_objects: list of (name, T_cam_obj, center (u, v), visible_fraction)."""
    seg = detector(rgb, depth)
    scores.seg.add(seg.labels, truth_labels)
    gts = [GroundTruthObject(perception.classes.index(n) + 1, c, vis) for n, _, c, vis in truth_objects]
    scores.det.add(seg.detections, gts)
    for name, T, (u, v), vis in truth_objects:
        if vis < 0.3:
            continue
        model = perception.models[name]
        net = perception.autoencoders[name]
        book = perception.codebooks[name]
        camera = perception.roi_camera(name)
        z = float(T[2, 3])
        label = perception.label(name)
        if perception.masked_rois:
            rois = [camera.crop(rgb, K, u, v, z, mask=seg.labels == label), camera.crop(rgb, K, u, v, z, mask=truth_labels == label)]
        else:
            rois = [camera.crop(rgb, K, u, v, z)] * 2
        best = book.best(encode_images(net, np.stack(rois)))
        errors = [rotation_error(pose_from_roi(K, u, v, z, book.grid.rotations(b))[:3, :3], T[:3, :3], model) for b in best]
        scores.rot[name].add(errors[0])
        scores.rot_true_mask.add(errors[1])


def synthetic_scores(perception: PerceptionModels, profile, n_scenes: int, renderer) -> dict:
    from selfpose.data.synthetic import SyntheticScenes

    cfg = replace(profile.segmentation.synthetic, width=640, height=480)
    scenes = SyntheticScenes(list(perception.models.values()), cfg, seed=profile.seed + 10_000, renderer=renderer)
    detector = ObjectDetector(perception.segmentation, perception.classes, perception.image_size)
    scores = Scores(perception.classes)
    for i in range(n_scenes):
        s = scenes.sample(i)
        objs = [(o.name, o.T_cam_obj, o.center, o.visible_fraction) for o in s.objects]
        score_frame(scores, perception, detector, s.rgb, s.depth, s.K, s.labels, objs)
    return scores.summary()


def world_scores(perception: PerceptionModels, profile, n_snapshots: int, catalog) -> dict:
    """Snapshots of the simulated world: 2–5 of the profile's objects, camera at 55° and 0.5 m, a random azimuth."""

    from selfpose.collect.waypoints import DEFAULT_POLICY
    from selfpose.geometry import project
    from selfpose.world.config import WorldConfig
    from selfpose.world.errors import UnreachablePose
    from selfpose.world.factory import make_world

    detector = ObjectDetector(perception.segmentation, perception.classes, perception.image_size)
    scores = Scores(perception.classes)
    names = list(perception.classes)
    for i in range(n_snapshots):
        rng = np.random.default_rng(profile.seed + 20_000 + i)
        with make_world(WorldConfig(seed=profile.seed + 20_000 + i), catalog) as world:
            k = int(rng.integers(2, min(5, len(names)) + 1))
            world.workspace.present(names=list(rng.choice(names, size=k, replace=False)), seed=i)
            wp = DEFAULT_POLICY.standard_view(world.workspace.centre, azimuth_deg=rng.uniform(100, 260))
            try:
                world.robot.move_camera_look_at(wp.eye, wp.target, wp.up)
            except UnreachablePose:
                continue
            frame = world.camera.capture()
            truth = world.oracle.truth(frame)
            labels = np.zeros(frame.rgb.shape[:2], np.int64)
            objs = []
            for inst, name in truth.names.items():
                visible = truth.mask(inst)
                labels[visible] = names.index(name) + 1
                full = int(world.oracle.full_mask(frame, inst).sum())
                T = truth.T_cam_obj[inst]
                centre = tuple(project(truth.K, T[:3, 3][None])[0])
                objs.append((name, T, centre, visible.sum() / full if full else 0.0))
            score_frame(scores, perception, detector, frame.rgb, frame.depth, frame.K, labels, objs)
    return scores.summary()


def host_reference(models, renderer) -> dict:
    """Two fixed workloads timed before training, so training times from different days can be compared.

    A training time means little without the speed of the machine it was
    measured on. The workloads do not follow the profile: a batch of 8
    synthetic scenes at 160×120 and a step of a 4-stage, width-16 RGB-D
    network with losses at full resolution.
    """
    import torch

    from selfpose.perception.segmentation import SegmentationNet, segmentation_loss
    from selfpose.precision import autocast, channels_last, resolve
    from selfpose.train.profiles import SegmentationTraining
    from selfpose.train.segmentation import net_config, scene_batches

    cfg = SegmentationTraining(batch_size=8, width=16, stages=4, use_depth=True, reuse_rotated=False, half_resolution_loss=False)
    batches = scene_batches(models, cfg, seed=12_345, renderer=renderer)
    batches(0)
    t0 = time.perf_counter()
    data = [batches(i) for i in range(1, 21)]
    scene_ms = (time.perf_counter() - t0) / 20 * 1000
    precision = resolve(cfg.precision)
    torch.manual_seed(0)
    net = SegmentationNet(net_config(models, cfg))
    if precision == "bf16":
        net = net.to(memory_format=torch.channels_last)
    opt = torch.optim.Adam(net.parameters(), lr=1e-4)

    def step(b) -> None:
        with autocast(precision):
            out = {k: v.float() for k, v in net(channels_last(b["rgb"], precision)).items()}
            loss = segmentation_loss(out, b["labels"], b["directions"], b["centre_depth"])["total"]
        opt.zero_grad()
        loss.backward()
        opt.step()

    for b in data[:3]:
        step(b)
    t0 = time.perf_counter()
    for b in data:
        step(b)
    return {"scene_batch_ms": scene_ms, "network_step_ms": (time.perf_counter() - t0) / len(data) * 1000}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--scenes", type=int, default=400)
    ap.add_argument("--snapshots", type=int, default=48)
    ap.add_argument("--json", type=Path, default=Path("out/bench_perception.json"))
    args = ap.parse_args()

    from selfpose.render.renderer import Renderer

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads {__import__('torch').get_num_threads()}")
    profile = get_profile(args.profile)
    catalog = Catalog()
    renderer = Renderer()
    ref = host_reference(profile_models(profile, catalog), renderer)
    print(f"host reference: a segmentation batch of synthetic scenes {ref['scene_batch_ms']:.0f} ms, a segmentation network step {ref['network_step_ms']:.0f} ms")
    t0 = time.perf_counter()
    perception = train_perception(profile, catalog, renderer=renderer, progress=True)
    train_s = time.perf_counter() - t0
    print(f"profile {profile.name}: {len(profile.objects)} objects; training + codebooks (or cache reuse) took {train_s / 60:.1f} min")
    result = {"profile": profile.name, "objects": list(profile.objects), "train_minutes": train_s / 60, "host_reference": ref}
    t0 = time.perf_counter()
    result["synthetic"] = synthetic_scores(perception, profile, args.scenes, renderer)
    print(f"synthetic test scenes ({args.scenes}, evaluated in {time.perf_counter() - t0:.0f} s)")
    _print(result["synthetic"])
    if args.snapshots > 0:
        t0 = time.perf_counter()
        world = world_scores(perception, profile, args.snapshots, catalog)
        result["world"] = world
        print(f"world snapshots ({args.snapshots}, evaluated in {time.perf_counter() - t0:.0f} s)")
        _print(world)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps(result, indent=2))
    print(f"wrote {args.json}")


def _print(s: dict) -> None:
    print(f"  mean F1 {s['mean_f1']:.3f}   detection {s['detection_rate']:.1%} of {s['detection_objects']} (median centre error {s['median_centre_error_px']:.1f} px)   rotation ≤15° {s['rotation_within_15deg']:.1%} of {s['rotation_rois']} RoIs (true mask {s['rotation_within_15deg_true_mask']:.1%})")
    for name, f1 in s["f1"].items():
        rot = s["rotation_per_object"].get(name, float("nan"))
        print(f"    {name:20s} F1 {f1:.3f}   rotation ≤15° {rot:.1%}")


if __name__ == "__main__":
    main()
