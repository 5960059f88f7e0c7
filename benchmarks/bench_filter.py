"""PoseRBPF's cost on world frames: a global search, a detection's initialization, a tracking step.

    .venv/bin/python benchmarks/bench_filter.py --frames 2 --repeats 3 --json out/bench_filter.json

The quick profile's five objects stand in one scene of the simulated cell; the
camera takes the first ``--frames`` way points of the collection sweep. For every
object of every frame, with the profile's networks (the cache's ``quick`` set) and
the RGB-D filter's settings:

- ``global``: a global search as initialization runs it when segmentation found
  nothing (``global_particles`` particles spread over the frame's depth,
  ``global_steps`` steps, no mask);
- ``detection``: an initialization around the true centre's pixel (``particles``
  particles, ``steps`` steps, the object's true mask standing in for its segmentation);
- ``tracking``: 100 particles started around the true pose (``init_at``) and stepped
  once, as a tracked object's filter starts again and steps.

Every timing includes making the filter (its codebooks are loaded before).

Each run is repeated ``--repeats`` times from the same seed; the medians are of
wall time, and the figures say whether every repeat gave the same pose. The oracle gives the masks and centres,
so this measures the filter's cost, not its accuracy (bench_estimation.py does that).
"""

from __future__ import annotations

import argparse
import json
import time
from dataclasses import replace
from functools import partial
from pathlib import Path

import numpy as np

from selfpose.collect.waypoints import DEFAULT_POLICY, reachable_views
from selfpose.estimation.initialization import InitSettings, PoseInitializer
from selfpose.estimation.rbpf import with_depth
from selfpose.geometry import project
from selfpose.machine import describe
from selfpose.objects.catalog import Catalog
from selfpose.render.renderer import Renderer
from selfpose.train.perception import load_perception
from selfpose.train.profiles import get_profile
from selfpose.world.config import WorldConfig
from selfpose.world.factory import make_world


def global_search(init, settings, f, name, mask, T) -> np.ndarray:
    """A global search: particles over the frame's depth, no mask (``mask`` and ``T`` unused)."""
    flt = init.make_filter(name, seed=1, settings=settings)
    flt.init_global(f.depth)
    return flt.run(f.rgb, f.depth, f.K, None, steps=settings.global_steps).T_cam_obj


def detection(init, settings, f, name, mask, T) -> np.ndarray:
    """An initialization around the true centre's pixel, masked by the true mask."""
    flt = init.make_filter(name, seed=1, settings=settings)
    flt.init_around(tuple(project(f.K, T[:3, 3][None])[0]), f.depth, fallback_z=float(T[2, 3]))
    return flt.run(f.rgb, f.depth, f.K, mask).T_cam_obj


def tracking_step(init, settings, f, name, mask, T) -> np.ndarray:
    """One step of 100 particles started around the true pose."""
    flt = init.make_filter(name, seed=1, settings=replace(settings, particles=100))
    flt.init_at(T, f.K)
    return flt.step(f.rgb, f.depth, f.K, mask).T_cam_obj


def _timed(work, repeats: int) -> tuple[float, bool]:
    """Median seconds of ``repeats`` calls of ``work`` (each returns a pose), and whether every call gave the first one's pose."""
    times, poses = [], []
    for _ in range(repeats):
        t0 = time.perf_counter()
        poses.append(work())
        times.append(time.perf_counter() - t0)
    return float(np.median(times)), all(np.array_equal(p, poses[0]) for p in poses)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--frames", type=int, default=2, help="way points of the sweep")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--seed", type=int, default=500)
    ap.add_argument("--json", help="write the figures to this file too")
    args = ap.parse_args()
    print(f"machine: {describe()}")
    catalog = Catalog()
    rows: dict[str, list[float]] = {"global": [], "detection": [], "tracking": []}
    repeatable = True
    with Renderer() as renderer:
        perception = load_perception(get_profile("quick"), catalog, renderer=renderer)
        names = list(perception.classes)
        settings = with_depth(InitSettings().filter)
        with make_world(WorldConfig(seed=args.seed), catalog) as world, PoseInitializer(perception, InitSettings(), renderer=renderer) as init:
            world.workspace.present(names=names, seed=args.seed)
            views, _ = reachable_views(world.robot, DEFAULT_POLICY.sweep(world.workspace.centre))
            for v in views[: args.frames]:
                world.robot.move_to_joints(v.joints)
                f = world.camera.capture()
                truth = world.oracle.truth(f)
                for i, n in truth.names.items():
                    if n not in names:
                        continue
                    mask, T = truth.mask(i), truth.T_cam_obj[i]
                    if mask.sum() < 100:
                        continue

                    for label, run in (("global", global_search), ("detection", detection), ("tracking", tracking_step)):
                        seconds, same = _timed(partial(run, init, settings, f, n, mask, T), args.repeats)
                        rows[label].append(seconds)
                        repeatable &= same
                    print(f"{n}: global {rows['global'][-1]:.2f} s, detection {rows['detection'][-1]:.3f} s, "
                          f"tracking step {rows['tracking'][-1] * 1000:.1f} ms", flush=True)
    results = {
        "machine": describe(),
        "objects": len(rows["global"]),
        "global_particles": settings.global_particles, "global_steps": settings.global_steps,
        "global_s_median": round(float(np.median(rows["global"])), 3),
        "detection_s_median": round(float(np.median(rows["detection"])), 4),
        "tracking_step_ms_median": round(float(np.median(rows["tracking"])) * 1000, 1),
        "repeats_gave_the_same_poses": repeatable,
    }
    print(json.dumps(results))
    if args.json:
        Path(args.json).write_text(json.dumps(results, indent=1))


if __name__ == "__main__":
    main()
