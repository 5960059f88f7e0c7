"""Pose initialization benchmark: PoseRBPF ± depth, ± SDF refinement, particle counts, the gate, time per object.

World frames of the simulated cell (all of the profile's objects on the table,
camera at 55° elevation and 0.5 m, a random reachable azimuth), scored against
the oracle's truth:

- ADD and ADD-S AUC (up to 10 cm) per object and mean, for the RGB filter, RGB
  + SDF refinement, the RGB-D filter and RGB-D + SDF, each at 50, 100, 200 and
  400 particles: one initialization attempt per object (no re-initialization),
  so these are the paper's pose-figure columns for synthetic-only networks;
- the initialization loop with its defaults (re-initializing failed objects
  within their 45 s budget): share of objects accepted; of the accepted, the
  share with ADD-S < 2 cm (the gate's precision) and < 1 cm; the recall (good
  poses, ADD-S < 2 cm, that were accepted);
- time per object, median and 90th percentile, by stage.

Usage: python benchmarks/bench_estimation.py [--profile quick] [--frames 40] [--particles 50 100 200 400] [--no-sweep]
       [--min-agreement A] [--cache DIR] [--json out/bench_estimation.json]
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

from selfpose.estimation.initialization import STAGES, InitSettings, PoseInitializer
from selfpose.evaluate.estimation import match_truth
from selfpose.evaluate.pose_metrics import auc, share_below
from selfpose.objects.catalog import Catalog
from selfpose.train.perception import load_perception
from selfpose.train.profiles import get_profile


def world_frames(names: list[str], n: int, seed: int, catalog):
    """Yield (frame, truth) for ``n`` world frames with every object of ``names`` on the table."""
    from selfpose.collect.waypoints import DEFAULT_POLICY
    from selfpose.world.config import WorldConfig
    from selfpose.world.errors import UnreachablePose
    from selfpose.world.factory import make_world

    made, i = 0, 0
    while made < n and i < 4 * n:
        rng = np.random.default_rng(seed + i)
        with make_world(WorldConfig(seed=seed + i), catalog) as world:
            world.workspace.present(names=names, seed=seed + i)
            wp = DEFAULT_POLICY.standard_view(world.workspace.centre, azimuth_deg=rng.uniform(100, 260))
            i += 1
            try:
                world.robot.move_camera_look_at(wp.eye, wp.target, wp.up)
            except UnreachablePose:
                continue
            frame = world.camera.capture()
            yield frame, world.oracle.truth(frame)
            made += 1


def score(results, truth, perception) -> list[dict]:
    rows = []
    for r in results:
        model = perception.models[r.name]
        _, e = match_truth(r.name, r.T_cam_obj, truth.T_cam_obj, truth.names, model)
        _, ef = match_truth(r.name, r.T_filter, truth.T_cam_obj, truth.names, model)
        rows.append({"name": r.name, "accepted": r.accepted, "reason": r.verdict.reason, "similarity": r.verdict.similarity, "depth_error_m": r.verdict.depth_error_m, "agreement": r.verdict.agreement, "attempts": r.attempts, "times": dict(r.times), "refined": e.to_dict(), "filter": ef.to_dict()})
    return rows


def summarise_variant(rows: list[dict], key: str, classes: list[str]) -> dict:
    out = {"add_auc": auc([r[key]["add_m"] for r in rows]), "add_s_auc": auc([r[key]["add_s_m"] for r in rows])}
    out["per_object"] = {c: {"add_auc": auc([r[key]["add_m"] for r in rows if r["name"] == c]), "add_s_auc": auc([r[key]["add_s_m"] for r in rows if r["name"] == c])} for c in classes}
    return out


def summarise_loop(rows: list[dict]) -> dict:
    acc = [r for r in rows if r["accepted"]]
    good = [r for r in rows if r["refined"]["add_s_m"] < 0.02]
    times = {s: [r["times"][s] for r in rows] for s in STAGES}
    total = [sum(r["times"].values()) for r in rows]
    return {
        "objects": len(rows),
        "accepted": len(acc) / len(rows) if rows else float("nan"),
        "accepted_add_s_below_2cm": share_below([r["refined"]["add_s_m"] for r in acc], 0.02),
        "accepted_add_s_below_1cm": share_below([r["refined"]["add_s_m"] for r in acc], 0.01),
        "recall_good_accepted": (sum(r["accepted"] for r in good) / len(good)) if good else float("nan"),
        "good_share": len(good) / len(rows) if rows else float("nan"),
        "add_s_auc": auc([r["refined"]["add_s_m"] for r in rows]),
        "add_auc": auc([r["refined"]["add_m"] for r in rows]),
        "time_median_s": float(np.median(total)),
        "time_p90_s": float(np.percentile(total, 90)),
        "stage_median_s": {s: float(np.median(v)) for s, v in times.items()},
        "stage_p90_s": {s: float(np.percentile(v, 90)) for s, v in times.items()},
        "attempts_mean": float(np.mean([r["attempts"] for r in rows])),
        "failure_reasons": _count([r["reason"].split(" (")[0].split(" <")[0].split(" >")[0] for r in rows if not r["accepted"]]),
    }


def agreement_thresholds(rows: list[dict], thresholds=(0.2, 0.3, 0.35, 0.4, 0.5)) -> dict[str, dict]:
    """What a depth-agreement threshold would have done to the loop's accepted poses: precision (ADD-S < 2 cm) and recall.

    Offline, from the rows: a pose accepted by the gate as run stays accepted
    when its agreement reaches the threshold. Re-initialization after such a
    rejection (which could find a better pose) is not simulated.
    """
    out = {}
    good = [r for r in rows if r["refined"]["add_s_m"] < 0.02]
    for t in thresholds:
        acc = [r for r in rows if r["accepted"] and not r["agreement"] < t]
        out[f"{t:g}"] = {"accepted": len(acc) / len(rows) if rows else float("nan"),
                         "precision_2cm": share_below([r["refined"]["add_s_m"] for r in acc], 0.02),
                         "recall": (sum(r["accepted"] and not r["agreement"] < t for r in good) / len(good)) if good else float("nan")}
    return out


def _count(items):
    out = {}
    for x in items:
        out[x] = out.get(x, 0) + 1
    return dict(sorted(out.items(), key=lambda kv: -kv[1]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--frames", type=int, default=40)
    ap.add_argument("--particles", type=int, nargs="*", default=[50, 100, 200, 400])
    ap.add_argument("--no-sweep", action="store_true", help="only the initialization loop")
    ap.add_argument("--seed", type=int, default=70_000)
    ap.add_argument("--gate-depth-over", choices=["both", "rendered"], default=None, help="pixels of the gate's depth error (default: the gate's setting)")
    ap.add_argument("--max-depth-error", type=float, default=None, help="the gate's e* in metres (default: its setting)")
    ap.add_argument("--min-agreement", type=float, default=None, help="the gate's depth agreement threshold (default: its setting)")
    ap.add_argument("--cache", type=Path, default=None, help="cache directory of the networks (default: selfpose's)")
    ap.add_argument("--json", type=Path, default=Path("out/bench_estimation.json"))
    args = ap.parse_args()

    import torch

    from selfpose.render.renderer import Renderer

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} cores, torch threads {torch.get_num_threads()}")
    profile = get_profile(args.profile)
    catalog = Catalog()
    renderer = Renderer()
    perception = load_perception(profile, catalog, cache_dir=args.cache, renderer=renderer)
    names = list(perception.classes)
    variants = [] if args.no_sweep else [(d, n) for d in (False, True) for n in args.particles]
    sweep = {f"{'rgbd' if d else 'rgb'}-{n}": [] for d, n in variants}
    loop_rows = []
    base = InitSettings()
    changes = {k: v for k, v in (("depth_error_over", args.gate_depth_over), ("max_depth_error_m", args.max_depth_error), ("min_agreement", args.min_agreement)) if v is not None}
    if changes:
        base = replace(base, gate=replace(base.gate, **changes))
    inits = {key: PoseInitializer(perception, replace(base, filter=replace(base.filter, particles=n, use_depth=d), max_attempts=1), renderer=renderer) for (d, n), key in zip(variants, sweep)}
    default = PoseInitializer(perception, base, renderer=renderer)
    t_start = time.perf_counter()
    for k, (frame, truth) in enumerate(world_frames(names, args.frames, args.seed, catalog)):
        for key, init in inits.items():
            sweep[key] += score(init(frame.rgb, frame.depth, frame.K, names), truth, perception)
        rows = score(default(frame.rgb, frame.depth, frame.K, names), truth, perception)
        loop_rows += rows
        ok = sum(r["accepted"] for r in rows)
        print(f"frame {k + 1}/{args.frames}: {ok}/{len(rows)} accepted, ADD-S (mm) " + ", ".join(f"{r['name']} {r['refined']['add_s_m'] * 1000:.0f}" for r in rows) + f"  [{time.perf_counter() - t_start:.0f} s]", flush=True)

    result = {"profile": profile.name, "objects": names, "frames": args.frames, "settings": {"filter": base.filter.__dict__, "refine": base.refine.__dict__, "gate": base.gate.__dict__}}
    result["sweep"] = {key: {"filter": summarise_variant(rows, "filter", names), "refined": summarise_variant(rows, "refined", names)} for key, rows in sweep.items()}
    result["loop"] = summarise_loop(loop_rows)
    result["loop_per_object"] = {c: summarise_loop([r for r in loop_rows if r["name"] == c]) for c in names}
    result["agreement_thresholds"] = agreement_thresholds(loop_rows)
    args.json.parent.mkdir(parents=True, exist_ok=True)
    args.json.write_text(json.dumps({**result, "rows": {"loop": loop_rows, **sweep}}, indent=1, default=float))

    print(f"\nADD / ADD-S AUC (one attempt per object, {len(loop_rows)} objects in {args.frames} frames)")
    print(f"{'variant':14s} {'filter ADD':>11s} {'ADD-S':>7s}   {'+SDF ADD':>9s} {'ADD-S':>7s}")
    for key, s in result["sweep"].items():
        print(f"{key:14s} {s['filter']['add_auc']:11.3f} {s['filter']['add_s_auc']:7.3f}   {s['refined']['add_auc']:9.3f} {s['refined']['add_s_auc']:7.3f}")
    for key, s in result["sweep"].items():
        print(f"  {key} + SDF per object ADD-S AUC: " + ", ".join(f"{c} {v['add_s_auc']:.3f}" for c, v in s["refined"]["per_object"].items()))
    L = result["loop"]
    print(f"\ninitialization loop ({base.filter.particles} particles, {'RGB-D' if base.filter.use_depth else 'RGB'} + SDF, ≤{base.max_attempts} attempts, {base.time_budget_s:g} s budget)")
    print(f"  accepted {L['accepted']:.1%}; of them ADD-S < 2 cm {L['accepted_add_s_below_2cm']:.1%}, < 1 cm {L['accepted_add_s_below_1cm']:.1%}; recall {L['recall_good_accepted']:.1%} of {L['good_share']:.1%} good")
    print("  a depth-agreement threshold on the accepted poses (offline, no re-initialization after it): "
          + "; ".join(f"≥ {t}: accepted {v['accepted']:.1%}, precision {v['precision_2cm']:.1%}, recall {v['recall']:.1%}" for t, v in result["agreement_thresholds"].items()))
    print(f"  ADD AUC {L['add_auc']:.3f}, ADD-S AUC {L['add_s_auc']:.3f}; attempts per object {L['attempts_mean']:.2f}; failures: {L['failure_reasons']}")
    print(f"  time per object median {L['time_median_s']:.2f} s, p90 {L['time_p90_s']:.2f} s; stages (median / p90): " + ", ".join(f"{s} {L['stage_median_s'][s]:.2f}/{L['stage_p90_s'][s]:.2f}" for s in STAGES))
    for c, s in result["loop_per_object"].items():
        print(f"    {c:18s} accepted {s['accepted']:.0%}, precision(2 cm) {s['accepted_add_s_below_2cm']:.0%}, ADD-S AUC {s['add_s_auc']:.3f}, median {s['time_median_s']:.2f} s")
    print(f"wrote {args.json}")


if __name__ == "__main__":
    main()
