"""PoseCNN against the particle filter (paper IV-B): ADD / ADD-S AUC per object and mean, time per object.

The world frames and the scoring are the pose initialization benchmark's
(``bench_estimation.py``: every object of the profile on the table, camera at
55° and 0.5 m, a random reachable azimuth, seeds 70,000 +; errors against the
oracle's truth). One estimate per object for every method, no re-initialization:

- PoseCNN: segmentation, Hough centre and predicted centre depth, the rotation
  head's quaternion; and PoseCNN + SDF refinement (the refinement the particle
  filter's poses get; PoseCNN + ICP's analogue);
- the particle filter (PoseRBPF) with RGB and with RGB-D likelihoods, before
  and after SDF refinement, at ``--particles`` particles.

Each method runs once per frame: its result before refinement and after it are
two columns. Time per object: segmentation + the estimate (+ refinement); the
gate's evaluation, which every method runs, apart.

Usage: python benchmarks/bench_posecnn.py [--profile quick] [--models NAME] [--cache DIR] [--frames 10] [--particles 100] [--json out/bench_posecnn.json]

With a fine-tuned set (--models quick-r1) every network is the fine-tuned one, the head included
(fine-tuned from its parent's on the set's collected scenes when the set has none yet).
"""

from __future__ import annotations

import argparse
import json
import os
import platform
import time
from dataclasses import asdict, replace
from datetime import UTC, datetime
from pathlib import Path

import numpy as np
import torch
from bench_estimation import score, summarise_variant, world_frames

from selfpose.data.roi_views import RoiViews
from selfpose.data.synthetic import SyntheticScenes
from selfpose.estimation.initialization import InitSettings, PoseInitializer
from selfpose.estimation.posecnn import PoseCNNEstimator, PoseCNNSettings
from selfpose.evaluate.pose_error import rotation_error
from selfpose.objects.catalog import Catalog
from selfpose.perception.roi import camera_rotation, roi_tensor
from selfpose.perception.rotation_head import mask_box, predict_rotations
from selfpose.rotations_torch import quaternion_to_matrix
from selfpose.train.perception import load_set, resolve_set
from selfpose.train.profiles import get_profile
from selfpose.train.rotation_head import load_set_rotation_head, set_rotation_head

HELD_OUT_SEED = 90_001  # synthetic scenes neither network trained on (they saw the profile's seed)
#: stages that make an estimate before refinement, per method (the evaluation is every method's)
ESTIMATE_STAGES = {"posecnn": ("segmentation", "regression"), "rbpf": ("segmentation", "filter")}


def object_times(rows: list[dict], family: str) -> dict:
    """Median (and 90th percentile) seconds per object: the estimate, + refinement, the evaluation."""
    est = [sum(r["times"][s] for s in ESTIMATE_STAGES[family]) for r in rows]
    ref = [e + r["times"]["refinement"] for e, r in zip(est, rows)]
    ev = [r["times"]["evaluation"] for r in rows]
    return {"estimate_median_s": float(np.median(est)), "estimate_p90_s": float(np.percentile(est, 90)),
            "refined_median_s": float(np.median(ref)), "refined_p90_s": float(np.percentile(ref, 90)),
            "evaluation_median_s": float(np.median(ev))}


def synthetic_rotation_errors(head, perception, synthetic, scenes: int, seed: int, min_pixels: int, renderer) -> dict[str, list[float]]:
    """Symmetry-aware rotation errors (degrees) of the head on held-out synthetic inputs, per object.

    A head on RoIs: ``scenes`` augmented RoIs per object, rendered as its training
    views are but from another stream (``seed``). A head on decoder maps: the
    objects of ``scenes`` held-out synthetic scenes, boxes from the true masks.
    """
    models = [perception.models[c] for c in perception.classes]
    out: dict[str, list[float]] = {c: [] for c in perception.classes}
    if head.cfg.features == "roi":
        for label, m in enumerate(models, start=1):
            views = RoiViews(m, head.cfg.roi_size, head.cfg.render_depth, seed=seed, renderer=renderer)
            inputs, _, R = views.batch(0, scenes)
            with torch.no_grad():
                q = head.forward_rois(roi_tensor(inputs), torch.full((len(inputs),), label))
            R_est = quaternion_to_matrix(q.double()).numpy()
            out[m.name] = [float(np.degrees(rotation_error(a, b, m))) for a, b in zip(R_est, R)]
        return out
    stream = SyntheticScenes(models, synthetic, seed=seed, renderer=renderer)
    for i in range(scenes):
        s = stream.sample(i, visibility=False)
        for k, o in enumerate(s.objects):
            mask = s.instances == k + 1
            if mask.sum() < min_pixels:
                continue
            R_roi = predict_rotations(head, perception.segmentation, s.rgb, s.depth, mask_box(mask)[None], np.array([o.label]), perception.image_size)[0]
            R = camera_rotation(s.K, *o.center, R_roi)
            out[o.name].append(float(np.degrees(rotation_error(R, o.T_cam_obj[:3, :3], models[o.label - 1]))))
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--particles", type=int, default=100)
    ap.add_argument("--seed", type=int, default=70_000)
    ap.add_argument("--no-rbpf", action="store_true", help="PoseCNN only")
    ap.add_argument("--synthetic", type=int, default=100, help="held-out synthetic inputs to score the head on (RoIs per object, or scenes for a head on decoder maps)")
    ap.add_argument("--models", default=None, help="model set (default: the profile's newest); its head is made first if it has none")
    ap.add_argument("--cache", type=Path, default=None, help="cache directory (default: selfpose's)")
    ap.add_argument("--json", type=Path, default=Path("out/bench_posecnn.json"))
    args = ap.parse_args()

    from selfpose.render.renderer import Renderer

    machine = f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads {torch.get_num_threads()}"
    print(f"machine: {machine}")
    profile = get_profile(args.profile)
    catalog = Catalog(args.cache)
    renderer = Renderer()
    model_set = resolve_set(profile, args.models, catalog, args.cache)
    perception = load_set(model_set, catalog, cache_dir=args.cache, renderer=renderer)
    names = list(perception.classes)
    t0 = time.perf_counter()
    trained = not model_set.rotation_head
    model_set = set_rotation_head(model_set, profile, perception.models, cache_dir=args.cache, renderer=renderer)
    head = load_set_rotation_head(model_set, perception)
    head_s = time.perf_counter() - t0
    print(f"model set {model_set.name}; rotation head: {'made in' if trained else 'loaded in'} {head_s:.0f} s ({model_set.steps.get('rotation head')} steps)")

    held_out = synthetic_rotation_errors(head, perception, profile.segmentation.synthetic, args.synthetic, HELD_OUT_SEED,
                                         profile.rotation_head_training.min_pixels, renderer)
    print(f"head ({head.cfg.features}) on held-out synthetic inputs, median rotation error (symmetry-aware): "
          + ", ".join(f"{c} {np.median(e):.1f}° ({len(e)})" for c, e in held_out.items() if e))

    base = InitSettings()
    methods = {"posecnn": PoseCNNEstimator(perception, head, PoseCNNSettings(refinement=True, refine=base.refine, gate=base.gate), renderer=renderer, cache_dir=args.cache)}
    if not args.no_rbpf:
        for depth in (False, True):
            s = replace(base, filter=replace(base.filter, particles=args.particles, use_depth=depth), max_attempts=1)
            methods[f"rbpf-{'rgbd' if depth else 'rgb'}-{args.particles}"] = PoseInitializer(perception, s, renderer=renderer, cache_dir=args.cache)
    rows: dict[str, list[dict]] = {m: [] for m in methods}
    t_start = time.perf_counter()
    for k, (frame, truth) in enumerate(world_frames(names, args.frames, args.seed, catalog)):
        for m, estimator in methods.items():
            rows[m] += score(estimator(frame.rgb, frame.depth, frame.K, names), truth, perception)
        pc = rows["posecnn"][-len(names):]
        print(f"frame {k + 1}/{args.frames}: PoseCNN ADD-S (mm) " + ", ".join(f"{r['name']} {r['filter']['add_s_m'] * 1000:.0f}/{r['refined']['add_s_m'] * 1000:.0f}" for r in pc)
              + f"  [{time.perf_counter() - t_start:.0f} s]", flush=True)

    table = {}
    for m, r in rows.items():
        family = "posecnn" if m == "posecnn" else "rbpf"
        label = "PoseCNN" if m == "posecnn" else f"PoseRBPF {'RGB-D' if 'rgbd' in m else 'RGB'} ({args.particles})"
        times = object_times(r, family)
        table[label] = {**summarise_variant(r, "filter", names), "time_median_s": times["estimate_median_s"], "time_p90_s": times["estimate_p90_s"]}
        table[f"{label} + SDF"] = {**summarise_variant(r, "refined", names), "time_median_s": times["refined_median_s"], "time_p90_s": times["refined_p90_s"]}
        table[label]["evaluation_median_s"] = table[f"{label} + SDF"]["evaluation_median_s"] = times["evaluation_median_s"]
    rot = {label: float(np.median([r["filter" if "SDF" not in label else "refined"]["rotation_deg"] for r in rows["posecnn"]])) for label in ("PoseCNN", "PoseCNN + SDF")}
    result = {"profile": profile.name, "models": model_set.name, "objects": names, "frames": args.frames, "machine": machine,
              "date": datetime.now(UTC).strftime("%Y-%m-%d %H:%M UTC"), "head_training_s": head_s if trained else None,
              "head_settings": asdict(profile.rotation_head_training), "methods": table, "posecnn_rotation_median_deg": rot,
              "held_out_synthetic_rotation_median_deg": {c: float(np.median(e)) if e else None for c, e in held_out.items()}}
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({**result, "rows": rows}, indent=1, default=float))

    n = len(rows["posecnn"])
    print(f"\nADD / ADD-S AUC (up to 10 cm), one estimate per object, {n} objects in {args.frames} frames")
    print(f"{'method':24s} {'ADD':>6s} {'ADD-S':>6s}   " + "  ".join(f"{c[:14]:>14s}" for c in names) + "   time/object median (p90)")
    for label, s in table.items():
        per = "  ".join(f"{s['per_object'][c]['add_auc']:.2f}/{s['per_object'][c]['add_s_auc']:.2f}".rjust(14) for c in names)
        print(f"{label:24s} {s['add_auc']:6.3f} {s['add_s_auc']:6.3f}   {per}   {s['time_median_s']:.2f} s ({s['time_p90_s']:.2f} s)")
    print("(per object: ADD / ADD-S AUC; time: segmentation + estimate (+ refinement); the gate's evaluation apart, "
          f"median {table['PoseCNN']['evaluation_median_s']:.2f} s for PoseCNN)")
    print(f"PoseCNN's median rotation error (symmetry-aware): {rot['PoseCNN']:.1f}° regressed, {rot['PoseCNN + SDF']:.1f}° refined")
    if not args.no_rbpf:
        rgb = table[f"PoseRBPF RGB ({args.particles}) + SDF"]
        beats = all(rgb[k] > table[p][k] for p in ("PoseCNN", "PoseCNN + SDF") for k in ("add_auc", "add_s_auc"))
        print(f"the paper's finding (RGB PoseRBPF + SDF beats PoseCNN with and without refinement, ADD and ADD-S): {'holds' if beats else 'does not hold'} here")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
