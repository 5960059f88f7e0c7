"""How fast the simulated world runs: camera frames per second and physics steps per second.

Run: ``python benchmarks/bench_world.py [--frames 10] [--objects 5] [--cache DIR]``.
Puts five catalog objects out (a fixed set, seed 0), points the camera at them
and reports, for ``capture()`` at 640×480 and 320×240 (TinyRenderer with
shadows plus the sensor model), frames per second and the share of the
renderer; then physics steps per second with the objects resting (arm holding)
and with the arm moving between tour way points (position control through
physics). Not a test: it asserts nothing beyond the world running.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np

from selfpose.collect.waypoints import DEFAULT_POLICY, ring_waypoints
from selfpose.objects.catalog import Catalog
from selfpose.world import WorldConfig, make_world
from selfpose.world.camera import SimCamera

OBJECTS = ["cracker_box", "tomato_soup_can", "mustard_bottle", "tuna_fish_can", "mug"]


def time_captures(camera, frames: int) -> tuple[float, float]:
    """(frames per second of capture(), mean seconds of the TinyRenderer call alone)."""
    camera.capture()  # warm-up: textures and shapes reach the renderer
    t0 = time.perf_counter()
    for _ in range(frames):
        camera.capture()
    fps = frames / (time.perf_counter() - t0)
    pose = camera._true_pose()
    t0 = time.perf_counter()
    for _ in range(frames):
        camera._render(pose)
    return fps, (time.perf_counter() - t0) / frames


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--frames", type=int, default=10)
    ap.add_argument("--objects", type=int, default=5)
    ap.add_argument("--cache", default=None, help="selfpose cache directory")
    args = ap.parse_args()

    print(f"machine: {platform.processor() or platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}")
    config = WorldConfig(seed=0)
    t0 = time.perf_counter()
    world = make_world(config, Catalog(args.cache), cache_dir=args.cache)
    names = world.workspace.present(names=OBJECTS[: args.objects], seed=0)
    print(f"world with {', '.join(names)} ready in {time.perf_counter() - t0:.1f} s (asset builds included)")
    policy = DEFAULT_POLICY
    wps = ring_waypoints(policy.target(world.workspace.centre), np.radians(policy.elevation_deg), policy.distance_m, 4, azimuth_range=(np.radians(120), np.radians(240)))
    world.robot.move_camera_look_at(wps[1].eye, wps[1].target, wps[1].up)

    print("\ncapture() with TinyRenderer shadows + sensor model:")
    for w, h in ((640, 480), (320, 240)):
        cam = world.camera if (w, h) == world.camera.resolution else \
            SimCamera(world._scene, world.robot, config.with_resolution(w, h))
        fps, render_s = time_captures(cam, args.frames)
        print(f"  {w}x{h}: {fps:5.2f} frames/s ({1000 / fps:6.1f} ms/frame, renderer {1000 * render_s:6.1f} ms)")

    scene = world._scene
    dt = config.physics.time_step
    n = 480
    t0 = time.perf_counter()
    scene.step(n)
    idle = n / (time.perf_counter() - t0)
    qs = [world.robot.inverse_kinematics(wp.pose, "camera") for wp in wps]
    start_sim, t0 = scene.time, time.perf_counter()
    for q in qs + qs[::-1]:
        world.robot.move_to_joints(q)
    wall = time.perf_counter() - t0
    moving = (scene.time - start_sim) / dt / wall
    print(f"\nphysics ({1 / dt:.0f} Hz steps, {len(names)} objects resting):")
    print(f"  arm holding: {idle:7.0f} steps/s ({idle * dt:5.1f}x real time)")
    print(f"  arm moving:  {moving:7.0f} steps/s ({moving * dt:5.1f}x real time, "
          f"{scene.time - start_sim:.1f} s of motion in {wall:.1f} s)")
    world.close()


if __name__ == "__main__":
    main()
