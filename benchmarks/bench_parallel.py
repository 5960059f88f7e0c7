"""Collection over 1 and 2 (or more) cells on Ray against one process, in one run: images per hour, speed-up, memory per worker.

    .venv/bin/python benchmarks/bench_parallel.py --scenes 4 --workers 1 2 --out out/bench_parallel

Every variant collects the same ``--scenes`` scenes (the quick profile's objects,
its newest networks, the same seeds) into its own dataset: first in one process
(no Ray), then with each ``--workers`` count. Figures per variant: wall time
(Ray's start included), images and instances, images per hour, the speed-up over
one process, each worker's peak resident memory, and the driver's time spent
moving scenes in. The labels are not scored here (bench_collection.py does).

``--profile-cost`` measures instead what one tracking frame's networks cost per
object in each profile (untrained weights: the time does not depend on them): the
auto-encoder on 100 RoIs, and the similarities and likelihood of 100 codes over the
profile's rotation grid. docs/scale.md scales the quick profile's measured scene
time to the paper profile's with these ratios.
"""

from __future__ import annotations

import argparse
import json
import resource
import shutil
import time
from pathlib import Path

import numpy as np

from selfpose.cli.cell import SimulatedCell
from selfpose.collect.loop import CollectSettings, Curriculum, read_run_log
from selfpose.collect.parallel import collect_parallel
from selfpose.collect.run import collect_in_cell
from selfpose.machine import describe
from selfpose.objects.catalog import Catalog
from selfpose.render.renderer import Renderer
from selfpose.train.perception import load_set, resolve_set
from selfpose.train.profiles import get_profile
from selfpose.world.config import WorldConfig
from selfpose.world.factory import make_world


def figures(out: Path, seconds: float) -> dict:
    records = read_run_log(out)
    images = sum(r.saved_images for r in records)
    instances = sum(sum(r.instances.values()) for r in records)
    workers = {}
    for r in records:
        if r.cell:
            w = workers.setdefault(r.cell["worker"], {"scenes": 0, "scene_s": 0.0, "cpu_s": 0.0, "startup_s": r.cell["startup_s"], "peak_rss_mb": 0.0})
            w["scenes"] += 1
            w["scene_s"] = round(w["scene_s"] + r.times.get("total", 0.0), 1)
            w["cpu_s"] = round(w["cpu_s"] + r.cell["cpu_s"], 1)
            w["peak_rss_mb"] = max(w["peak_rss_mb"], r.cell["peak_rss_mb"])
    return {"seconds": round(seconds, 1), "scenes": len(records), "images": images, "instances": instances,
            "images_per_hour": round(images * 3600 / seconds), "scene_s_mean": round(sum(r.times.get("total", 0) for r in records) / max(len(records), 1), 1),
            "workers": workers}


def profile_cost() -> dict:
    """Per object and frame, for 100 particles: the encoder's and the grid's seconds in each profile (medians of 5)."""
    import torch

    from selfpose.perception.autoencoder import Autoencoder
    from selfpose.perception.rotation_grid import RotationGrid

    def median_s(fn, n=5):
        fn()
        times = []
        for _ in range(n):
            t0 = time.perf_counter()
            fn()
            times.append(time.perf_counter() - t0)
        return float(np.median(times))

    out = {}
    with torch.no_grad():
        for name in ("quick", "paper"):
            prof = get_profile(name)
            cfg = prof.autoencoder.net
            net = Autoencoder(cfg).eval()
            rois = torch.rand(100, 3, cfg.roi_size, cfg.roi_size)
            grid = RotationGrid(prof.codebook.step_deg)
            codebook = torch.nn.functional.normalize(torch.rand(grid.size, cfg.code_dim), dim=1)
            codes = net.encode(rois)
            out[name] = {"roi_px": cfg.roi_size, "grid_cells": grid.size,
                         "encoder_100_rois_s": round(median_s(lambda net=net, rois=rois: net.encode(rois)), 4),
                         "grid_likelihood_s": round(median_s(lambda c=codes, b=codebook: torch.exp(-((1 - c @ b.T) / 0.05) ** 2)), 4)}
    out["paper_over_quick"] = {k: round(out["paper"][k] / out["quick"][k], 2) for k in ("encoder_100_rois_s", "grid_likelihood_s")}
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--scenes", type=int, default=4)
    ap.add_argument("--workers", type=int, nargs="+", default=[1, 2])
    ap.add_argument("--single", type=int, default=None, help="single-object scenes at the start (default: one per object)")
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--out", default="out/bench_parallel")
    ap.add_argument("--no-single-process", action="store_true")
    ap.add_argument("--profile-cost", action="store_true", help="measure each profile's per-frame network cost instead")
    ap.add_argument("--json", help="write the figures to this file too")
    args = ap.parse_args()
    print(f"machine: {describe()}")
    if args.profile_cost:
        cost = profile_cost()
        print(json.dumps(cost, indent=1))
        if args.json:
            Path(args.json).write_text(json.dumps(cost, indent=1))
        return
    prof = get_profile("quick")
    catalog = Catalog()
    model_set = resolve_set(prof, None, catalog)
    names = list(prof.objects)
    settings = CollectSettings(scenes=args.scenes, curriculum=Curriculum(single_object_scenes=args.single), seed=args.seed)
    world = WorldConfig(seed=args.seed)
    root = Path(args.out)
    shutil.rmtree(root, ignore_errors=True)
    results = {"model_set": model_set.name, "scenes": args.scenes}

    if not args.no_single_process:
        out = root / "one_process"
        t0 = time.perf_counter()
        cpu0 = resource.getrusage(resource.RUSAGE_SELF)
        with Renderer() as renderer:
            perception = load_set(model_set, catalog, renderer=renderer)
            with make_world(world, catalog) as w:
                collect_in_cell(w.robot, w.camera, w.workspace, perception, settings, out, names, renderer=renderer, progress=False)
        results["one_process"] = figures(out, time.perf_counter() - t0)
        cpu1 = resource.getrusage(resource.RUSAGE_SELF)
        results["one_process"]["peak_rss_mb"] = round(cpu1.ru_maxrss / 1024, 1)
        cpu_s = (cpu1.ru_utime + cpu1.ru_stime) - (cpu0.ru_utime + cpu0.ru_stime)
        results["one_process"]["cpu_s"] = round(cpu_s, 1)
        results["one_process"]["cores_busy"] = round(cpu_s / results["one_process"]["seconds"], 2)  # of this machine's cores, on average
        print("one process", json.dumps(results["one_process"]), flush=True)

    cell = SimulatedCell(model_set.name, settings, world)
    models = {n: catalog.get(n) for n in names}
    for k in args.workers:
        out = root / f"workers_{k}"
        t0 = time.perf_counter()
        collect_parallel(cell, settings, out, names, models, workers=k, progress=True)
        results[f"workers_{k}"] = figures(out, time.perf_counter() - t0)
        print(f"{k} workers", json.dumps(results[f"workers_{k}"]), flush=True)
    base = results.get("one_process", results.get(f"workers_{args.workers[0]}"))
    for k in args.workers:
        results[f"workers_{k}"]["speed_up"] = round(results[f"workers_{k}"]["images_per_hour"] / max(base["images_per_hour"], 1), 2)
        results[f"workers_{k}"]["speed_up_wall"] = round(base["seconds"] / results[f"workers_{k}"]["seconds"], 2)
    print(json.dumps(results, indent=1))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
