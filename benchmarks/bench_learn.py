"""New objects end to end: import a scan, estimate it at once, let the robot teach the networks its look.

    .venv/bin/python benchmarks/bench_learn.py --out out/bench_learn [--objects sugar_box bleach_cleanser banana] [--untextured banana]

Each object is a scan-like stand-in for a real YCB scan: the built-in model's
mesh written as an OBJ with its physical texture (the look a scanner records),
with no bottom and a few percent of its triangles missing (non-watertight), under
a new name (``scan_<object>``), so the networks never saw it. For each, as a user
would, with the profile's newest model set (the quick profile's networks must be
trained first, ``selfpose loop`` or ``make demo``):

1. ``objects add`` (library calls): import, the auto-encoder and codebook, a new
   model set knowing it by auto-encoder only; the time to there, and to the first
   verified pose in a world frame (the standard view, the object beside two known ones);
2. ``selfpose learn`` (:class:`~selfpose.pipeline.learn.LearnJob` in simulation):
   its report's F1 per object before and after (95% paired intervals over the
   held-out images), the new object's ADD-S AUC before and after, the stage times.

Objects named with ``--untextured`` are imported with ``untextured=True``: the
networks learn from a plain albedo while the world shows the texture. Prints one
JSON line per object and keeps ``<out>/summary.json`` (the latest run of each object measured there).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from pathlib import Path

import numpy as np
from PIL import Image

from selfpose.collect.waypoints import default_view
from selfpose.estimation.initialization import PoseInitializer
from selfpose.evaluate.learn import SimulatedLearn
from selfpose.objects.catalog import Catalog
from selfpose.objects.importer import import_model
from selfpose.pipeline.learn import LearnJob, LearnSettings
from selfpose.train.perception import add_object, load_set, resolve_set
from selfpose.train.profiles import get_profile
from selfpose.world.config import WorldConfig
from selfpose.world.factory import make_world


def write_scan(model, folder: Path, holes: float = 0.03, seed: int = 0) -> Path:
    """``model``'s mesh as an OBJ + MTL + PNG with its physical texture, its bottom and a share ``holes`` of its triangles removed."""
    folder.mkdir(parents=True, exist_ok=True)
    v, f, uv = np.asarray(model.vertices), np.asarray(model.faces), model.uv
    centres = v[f].mean(axis=1)
    keep = (centres[:, 2] > v[:, 2].min() + 0.003) & (np.random.default_rng(seed).random(len(f)) > holes)
    lines = ["mtllib scan.mtl", "usemtl scan"] + [f"v {x:.6f} {y:.6f} {z:.6f}" for x, y, z in v]
    texture = model.physical.texture
    if texture is not None and uv is not None:
        Image.fromarray(texture).save(folder / "texture.png")
        (folder / "scan.mtl").write_text("newmtl scan\nKd 1 1 1\nmap_Kd texture.png\n")
        lines += [f"vt {s:.6f} {t:.6f}" for s, t in uv]
        lines += [f"f {a + 1}/{a + 1} {b + 1}/{b + 1} {c + 1}/{c + 1}" for a, b, c in f[keep]]
    else:  # a vertex-coloured model: the colours per vertex, as scanners export them
        colours = np.asarray(model.physical.vertex_colors, dtype=np.float64) / 255.0
        (folder / "scan.mtl").write_text("newmtl scan\nKd 1 1 1\n")
        lines = lines[:2] + [f"v {x:.6f} {y:.6f} {z:.6f} {r:.4f} {g:.4f} {b:.4f}" for (x, y, z), (r, g, b) in zip(v, colours)]
        lines += [f"f {a + 1} {b + 1} {c + 1}" for a, b, c in f[keep]]
    (folder / "scan.obj").write_text("\n".join(lines) + "\n")
    return folder / "scan.obj"


def first_pose(perception, name: str, known: list[str], catalog, cache, seed: int) -> dict:
    """The standard view of the new object beside two known ones; its initialization's verdict, time and true ADD-S."""
    from selfpose.evaluate.pose_error import add_s

    with make_world(WorldConfig(seed=seed), catalog, cache) as w:
        w.workspace.present(names=[name, *known[:2]], seed=seed)
        view = default_view(w.workspace.centre)
        w.robot.move_camera_look_at(view.eye, view.target, view.up)
        frame = w.camera.capture()
        names = [n for n in w.workspace.names() if n in perception.objects]
        t0 = time.perf_counter()
        with PoseInitializer(perception, cache_dir=cache) as init:
            results = init(frame.rgb, frame.depth, frame.K, names)
        elapsed = time.perf_counter() - t0
        truth = w.oracle.truth(frame)
    r = next(r for r in results if r.name == name)
    T = truth.T_cam_obj[next(i for i, n in truth.names.items() if n == name)]
    model = perception.models[name]
    err = add_s(r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], T[:3, :3], T[:3, 3], model.vertices) if r.T_cam_obj is not None else float("inf")
    return {"accepted": bool(r.accepted), "reason": r.verdict.reason, "add_s_mm": 1000 * err, "seconds": elapsed, "attempts": r.attempts}


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--out", type=Path, default=Path("out/bench_learn"))
    ap.add_argument("--objects", nargs="+", default=["sugar_box", "bleach_cleanser", "banana"])
    ap.add_argument("--untextured", nargs="*", default=["banana"])
    ap.add_argument("--profile", default="quick")
    ap.add_argument("--cache", type=Path, default=None)
    ap.add_argument("--models", default=None, help="the model set the objects join (default: the profile's newest)")
    ap.add_argument("--single", type=int, default=2)
    ap.add_argument("--clutter", type=int, default=2)
    ap.add_argument("--heldout", type=int, default=6)
    args = ap.parse_args()
    profile = get_profile(args.profile)
    catalog = Catalog(args.cache)
    base = resolve_set(profile, args.models, catalog, args.cache)
    rows = []
    for k, source in enumerate(args.objects):
        name = f"scan_{source}"
        untextured = source in args.untextured
        t0 = time.perf_counter()
        result = import_model(write_scan(catalog.get(source), args.out / "scans" / name, seed=k), name=name, untextured=untextured)
        catalog.add(result.model, overwrite=True)
        added = add_object(base, catalog.get(name), profile, cache_dir=args.cache)
        t_add = time.perf_counter() - t0
        perception = load_set(added, catalog, cache_dir=args.cache)
        pose = first_pose(perception, name, [n for n in base.segmented], catalog, args.cache, seed=300 + k)
        defaults = LearnSettings()
        settings = replace(defaults, single_scenes=args.single, clutter_scenes=args.clutter, heldout=replace(defaults.heldout, scenes=args.heldout))
        t1 = time.perf_counter()
        job = LearnJob(args.out / name, SimulatedLearn.harness(), name, profile, parent=added.name, settings=settings, cache_dir=args.cache, say=print)
        job.run()
        t_learn = time.perf_counter() - t1
        doc = json.loads((args.out / name / "results" / "learn.json").read_text())["figures"]
        row = {"object": name, "untextured": untextured, "warnings": result.warnings, "add_s": t_add, "first_pose": pose,
               "to_first_pose_s": t_add + pose["seconds"], "learn_s": t_learn, "stages": doc["stages"], "f1": doc["f1"], "f1_gain": doc["f1_gain"],
               "add_s_auc": doc["add_s_auc"]}
        rows.append(row)
        print(json.dumps(row), flush=True)
        summary = args.out / "summary.json"  # every object measured into this folder, the latest run of each
        earlier = [r for r in (json.loads(summary.read_text()) if summary.is_file() else []) if r["object"] != name]
        summary.write_text(json.dumps([*earlier, row], indent=1))


if __name__ == "__main__":
    main()
