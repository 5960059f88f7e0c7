"""Motion planners measured on the same problems: RRTConnect (with shortcutting) against RRT*.

Run: ``python benchmarks/bench_planning.py [--pairs 20] [--objects 4] [--seed 0] [--rrtstar-time 1 3] [--cache DIR]``.

A noiseless simulated cell gets ``--objects`` catalog objects; their true poses
(from the oracle) stand in for the estimates. Start and goal configurations
are inverse-kinematics solutions of random hand-down poses over the workspace
(5–35 cm above the table, random yaw), kept when free; pairs whose straight
joint-space segment is free are redrawn, so every problem needs a planner. The
planners run without the straight-segment shortcut, one attempt each, on the
same pairs. For each it prints: solved share, median and 90th-percentile
planning time (wall clock, including shortcutting and time parametrization),
median path length before and after simplification (radians, Euclidean in
joint space), and the median number of collision checks.

Not a test: its figures chose the planner default recorded in
``selfpose.interaction.planning``. On a 2-core CPU shared with other work the
times are noisy; compare planners within one run.
"""

from __future__ import annotations

import argparse
import dataclasses
import platform
import time

import numpy as np

from selfpose.geometry import make_transform
from selfpose.interaction.planning import CollisionScene, EstimatedObject, MotionPlanner, PlannerSettings, densify
from selfpose.objects.catalog import Catalog
from selfpose.rotations import rot_z
from selfpose.world import WorldConfig, make_world, noiseless

HEIGHT_RANGE_M = (0.05, 0.35)  # grasp frame above the table for start and goal poses
DRAWS_PER_PAIR = 200  # random poses tried per pair before giving up
OBJECTS = ("cracker_box", "mustard_bottle", "tomato_soup_can", "sugar_box", "pitcher_base", "bleach_cleanser")


def hand_down_pose(rng: np.random.Generator, centre: np.ndarray, half_extent: tuple[float, float]) -> np.ndarray:
    """A random grasp-frame pose (4, 4): pointing down over the workspace, random yaw, metres."""
    xy = rng.uniform(centre[:2] - half_extent, centre[:2] + half_extent)
    z = rng.uniform(*HEIGHT_RANGE_M)
    R = rot_z(rng.uniform(-np.pi, np.pi)) @ np.diag([1.0, -1.0, -1.0])
    return make_transform(R, [xy[0], xy[1], z])


def free_configuration(robot, scene: CollisionScene, rng, centre, half_extent) -> np.ndarray | None:
    for _ in range(DRAWS_PER_PAIR):
        try:
            q = robot.inverse_kinematics(hand_down_pose(rng, centre, half_extent), frame="grasp")
        except Exception:  # unreachable: draw again
            continue
        if scene.is_free(q):
            return q
    return None


def problems(robot, scene: CollisionScene, count: int, rng, centre, half_extent, check_step: float) -> list[tuple[np.ndarray, np.ndarray]]:
    out = []
    while len(out) < count:
        a = free_configuration(robot, scene, rng, centre, half_extent)
        b = free_configuration(robot, scene, rng, centre, half_extent)
        if a is None or b is None:
            raise RuntimeError("could not draw free configurations; fewer objects?")
        if not scene.path_is_free(densify(np.stack([a, b]), check_step)):
            out.append((a, b))
    return out


def measure(planner: MotionPlanner, pairs, settings: PlannerSettings) -> dict[str, float]:
    times, raw, final, checks, ok = [], [], [], [], 0
    for a, b in pairs:
        c0 = planner.scene.checks
        r = planner.plan(a, b, settings=settings)
        times.append(r.time_s)
        checks.append(planner.scene.checks - c0)
        if r.ok:
            ok += 1
            raw.append(r.raw_length_rad)
            final.append(r.length_rad)
    return {
        "solved": ok / len(pairs),
        "median_s": float(np.median(times)),
        "p90_s": float(np.percentile(times, 90)),
        "raw_rad": float(np.median(raw)) if raw else float("nan"),
        "final_rad": float(np.median(final)) if final else float("nan"),
        "checks": float(np.median(checks)),
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--pairs", type=int, default=20)
    ap.add_argument("--objects", type=int, default=4)
    ap.add_argument("--seed", type=int, default=0)
    ap.add_argument("--rrtstar-time", type=float, nargs="+", default=[1.0, 3.0], help="RRT* budgets to measure, seconds")
    ap.add_argument("--cache", default=None)
    args = ap.parse_args()

    world = make_world(noiseless(WorldConfig(seed=args.seed)).with_resolution(160, 120), Catalog(args.cache), cache_dir=args.cache)
    names = world.workspace.present(names=list(OBJECTS[: args.objects]), seed=args.seed)
    estimates = [EstimatedObject(f"{o.name}#{o.instance_id}", o.model, world.oracle.T_base_obj(o.instance_id)) for o in world.oracle.objects()]
    scene = CollisionScene(T_hand_cam=world.robot.T_hand_cam)
    scene.set_objects(estimates)
    base = PlannerSettings(try_direct=False, attempts=1)
    planner = MotionPlanner(scene, world.robot.joint_limits, base)
    rng = np.random.default_rng(args.seed)
    half = np.asarray(world.config.workspace.half_extent)
    t = time.perf_counter()
    pairs = problems(world.robot, scene, args.pairs, rng, np.asarray(world.workspace.centre), half, base.check_step_rad)
    print(f"{platform.processor() or platform.machine()}, {len(pairs)} start/goal pairs among {', '.join(names)} "
          f"(drawn in {time.perf_counter() - t:.1f} s); every straight segment collides")
    configs = {"RRTConnect + shortcut": base, "RRTConnect + shortcut + B-spline": dataclasses.replace(base, smooth=True)}
    for budget in args.rrtstar_time:
        configs[f"RRT* {budget:g} s + shortcut"] = dataclasses.replace(base, algorithm="rrtstar", rrtstar_time_s=budget)
    configs[f"RRT* {args.rrtstar_time[0]:g} s, OMPL's range"] = dataclasses.replace(
        base, algorithm="rrtstar", rrtstar_time_s=args.rrtstar_time[0], rrtstar_range_rad=0.0)
    configs["RRTConnect, OMPL's range"] = dataclasses.replace(base, range_rad=0.0)
    print(f"{'planner':34s} {'solved':>7s} {'median s':>9s} {'p90 s':>7s} {'raw rad':>8s} {'final rad':>9s} {'checks':>7s}")
    for label, settings in configs.items():
        m = measure(planner, pairs, settings)
        print(f"{label:34s} {m['solved']:7.0%} {m['median_s']:9.3f} {m['p90_s']:7.3f} {m['raw_rad']:8.2f} {m['final_rad']:9.2f} {m['checks']:7.0f}")
    scene.close()
    world.close()


if __name__ == "__main__":
    main()
