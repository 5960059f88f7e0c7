"""Objects the synthetic networks cannot see: what the loop labels of them, and what the gate's terms say about their poses.

    .venv/bin/python benchmarks/bench_unseen.py --scenes 4 --out out/bench_unseen [--objects power_drill pudding_box]

The quick profile's networks plus, for the named objects it lacks,
auto-encoders and codebooks trained as the quick profile trains them:
pudding_box and power_drill are the two objects whose world appearance is a
product update of their catalog texture (docs/objects.md). An object outside
the profile has no segmentation class, so every initialization is global, as
the paper's curriculum does for single objects the segmentation misses; one in
the profile (pudding_box since it joined) has a class trained on its catalog
look. The loop runs single-object scenes of them as collection does (scene
fusion, shape-only candidates where colour fails); every initialization
attempt is logged with the gate's terms (s, e, points, the shape check) and the
pose's true ADD-S, so the gate can be studied as a classifier for these
objects, and the saved labels are scored against the truth.
"""

from __future__ import annotations

import argparse
import json
import shutil
from collections import defaultdict
from dataclasses import replace
from pathlib import Path

import numpy as np

from selfpose.collect.loop import Collector, CollectSettings, Curriculum, read_run_log
from selfpose.collect.waypoints import DEFAULT_POLICY
from selfpose.estimation.initialization import InitSettings, PoseInitializer
from selfpose.estimation.rbpf import with_depth
from selfpose.estimation.tracking import PoseTracker
from selfpose.evaluate.estimation import match_truth
from selfpose.evaluate.labels import TRUTH_LOG, label_errors
from selfpose.objects.catalog import Catalog
from selfpose.perception.codebook import cached_codebook
from selfpose.perception.models import load_autoencoder
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.render.renderer import Renderer
from selfpose.train.autoencoder import autoencoder_meta
from selfpose.train.perception import autoencoder_checkpoint, load_perception
from selfpose.train.profiles import get_profile
from selfpose.world.config import WorldConfig
from selfpose.world.factory import make_world

UNSEEN = ("pudding_box", "power_drill")


def perception_with_unseen(catalog, renderer, objects=UNSEEN):
    prof = get_profile("quick")
    base = load_perception(prof, catalog, renderer=renderer)
    models, nets, books = {}, {}, {}
    for n in objects:
        if n in base.models:
            continue
        model = catalog.get(n)
        net, _ = load_autoencoder(autoencoder_checkpoint(prof, model), expect_meta=autoencoder_meta(model, prof.autoencoder, prof.seed))
        models[n], nets[n] = model, net
        books[n] = cached_codebook(model, net, RotationGrid(prof.codebook.step_deg), prof.autoencoder.render_depth, renderer=renderer)
    return base.with_objects(models, nets, books)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--out", default="out/bench_unseen")
    ap.add_argument("--rgb", action="store_true", help="RGB filter instead of RGB-D")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--objects", nargs="+", default=list(UNSEEN))
    ap.add_argument("--json")
    args = ap.parse_args()
    out = Path(args.out)
    if out.exists():
        shutil.rmtree(out)
    catalog = Catalog()
    attempts = []
    with Renderer() as renderer:
        perception = perception_with_unseen(catalog, renderer, args.objects)
        settings = InitSettings() if args.rgb else replace(InitSettings(), filter=with_depth(InitSettings().filter))
        with make_world(WorldConfig(seed=args.seed), catalog) as world, PoseInitializer(perception, settings, renderer=renderer) as init:
            def logged(rgb, depth, K, names, hints=None, settings=None, support=None):
                poses = init(rgb, depth, K, names, hints=hints, settings=settings, support=support)
                frame_truth = {o.name: world.oracle.T_cam_obj(o.instance_id) for o in world.oracle.objects()}
                for p in poses:
                    truth = {1: frame_truth[p.name]} if p.name in frame_truth else {}
                    e = match_truth(p.name, p.T_cam_obj, truth, dict.fromkeys(truth, p.name), perception.models[p.name])[1]
                    attempts.append({"name": p.name, "accepted": p.accepted, "shape": p.verdict.shape, "hint": bool(hints), "method": p.method,
                                     "attempts": p.attempts, "s": p.verdict.similarity,
                                     "e_m": p.verdict.depth_error_m, "points": p.verdict.points, "reason": p.verdict.reason, "add_s_m": e.add_s_m})
                return poses

            cs = CollectSettings(scenes=args.scenes, curriculum=Curriculum(single_object_scenes=args.scenes), interaction="none", seed=args.seed,
                                 policy=replace(DEFAULT_POLICY, frame_step_deg=20.0))
            out.mkdir(parents=True)

            def on_frame(frame, tracked, saved):  # the truth of every saved frame, paired with the saved labels afterwards
                if saved:
                    truth = world.oracle.truth(frame)
                    with (out / TRUTH_LOG).open("a") as f:
                        f.write(json.dumps({n: truth.T_cam_obj[i].tolist() for i, n in truth.names.items()}) + "\n")

            collector = Collector(world.robot, world.camera, world.workspace, logged, None, cs, models=perception.models, renderer=renderer,
                                  tracker_factory=lambda seed: PoseTracker(init, cs.track, seed=seed), on_frame=on_frame)
            summary = collector.run(out, list(args.objects))
    labels = label_errors(out, catalog) or {}
    per = defaultdict(lambda: {"attempts": 0, "accepted": 0, "good_under_2cm": 0})
    for a in attempts:
        d = per[a["name"]]
        d["attempts"] += 1
        d["accepted"] += a["accepted"]
        d["good_under_2cm"] += a["add_s_m"] < 0.02
    records = read_run_log(out)
    result = {"scenes": summary.scenes, "images": summary.images, "instances": summary.instances, "interventions": summary.interventions,
              "per_object_attempts": dict(per), "attempts": attempts,
              "labels": {n: {"instances": len(v), "add_s_median_mm": round(float(np.median(v)) * 1000, 2), "under_1cm": round(float((np.array(v) < 0.01).mean()), 3),
                             "over_2cm": round(float((np.array(v) > 0.02).mean()), 3)} for n, v in labels.items()},
              "scene_errors": [r.error for r in records],
              "fusion": [{n: v for n, v in r.fusion.items() if not n.startswith("_")} for r in records]}
    good = [a for a in attempts if a["add_s_m"] < 0.02]
    result["good_poses"] = [{k: a[k] for k in ("name", "s", "e_m", "points", "add_s_m")} for a in good]
    print(json.dumps({k: v for k, v in result.items() if k != "attempts"}, indent=1, default=float))
    if args.json:
        Path(args.json).write_text(json.dumps(result, indent=1, default=float))
    s = np.array([a["s"] for a in attempts], dtype=float)
    print("s of all attempts: median", np.nanmedian(s) if len(s) else None)


if __name__ == "__main__":
    main()
