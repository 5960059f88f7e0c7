"""How fast the system's renderer draws: RoI views per second (batched) and full frames per second.

Run: ``python benchmarks/bench_render.py [--views 2048] [--frames 50]``. Prints
the machine (CPU count, GL renderer) and, for a textured 20,480-triangle mesh,
128×128 RoI views per second in batched mode for a few views-per-draw settings
and one view per draw for comparison; then 640×480 frames per second with five
objects. Not a test: it asserts nothing beyond the renderer running.
"""

from __future__ import annotations

import argparse
import os
import platform
import time

import numpy as np
import trimesh
from scipy.spatial.transform import Rotation

from selfpose.geometry import intrinsics, make_transform
from selfpose.objects.model import Material, ObjectModel
from selfpose.render import Renderer


def textured_ellipsoid(name: str, radii: tuple[float, float, float], subdivisions: int = 5, seed: int = 0) -> ObjectModel:
    """An icosphere (20·4^s triangles) scaled to an ellipsoid, with spherical UVs and a checker texture."""
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=1.0)
    unit = mesh.vertices
    vertices = unit * np.asarray(radii)
    normals = unit / np.asarray(radii)
    normals /= np.linalg.norm(normals, axis=1, keepdims=True)
    uv = np.stack([0.5 + np.arctan2(unit[:, 1], unit[:, 0]) / (2 * np.pi), 0.5 + np.arcsin(np.clip(unit[:, 2], -1, 1)) / np.pi], 1)
    rng = np.random.default_rng(seed)
    yy, xx = np.mgrid[:512, :512]
    base = rng.integers(60, 230, size=(2, 3))
    checker = ((xx // 32 + yy // 32) % 2)[..., None]
    texture = np.where(checker == 1, base[0], base[1]).astype(np.uint8)
    material = Material(texture=texture, specular=0.3, shininess=20.0)
    return ObjectModel(name, vertices, mesh.faces, normals, uv, material, material)


def random_poses(n: int, distance: float, seed: int, spread: float = 0.0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    R = Rotation.random(n, random_state=seed).as_matrix()
    t = np.tile([0.0, 0.0, distance], (n, 1))
    t[:, :2] += rng.uniform(-spread, spread, size=(n, 2))
    return make_transform(R, t)


def time_best(fn, repeats: int) -> tuple[float, float]:
    """Smallest wall time and smallest process CPU time (all threads) of ``repeats`` calls, seconds.

    On a shared machine the wall time depends on the neighbours' load; the CPU
    time, summed over llvmpipe's threads, much less.
    """
    best_wall = best_cpu = float("inf")
    for _ in range(repeats):
        wall, cpu = time.perf_counter(), time.process_time()
        fn()
        best_wall = min(best_wall, time.perf_counter() - wall)
        best_cpu = min(best_cpu, time.process_time() - cpu)
    return best_wall, best_cpu


def rate(label: str, count: int, times: tuple[float, float], unit: str = "views") -> None:
    wall, cpu = times
    print(f"  {label:38s} {count / wall:9.1f} {unit}/s  ({1e3 * wall / count:7.3f} ms wall, {1e3 * cpu / count:7.3f} ms CPU per {unit[:-1]})")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--views", type=int, default=2048, help="RoI views per batched measurement")
    parser.add_argument("--single-views", type=int, default=64, help="views for the one-view-per-draw baseline")
    parser.add_argument("--frames", type=int, default=40, help="640x480 frames per measurement")
    parser.add_argument("--repeats", type=int, default=2)
    parser.add_argument("--per-draw", type=int, nargs="+", default=[32, 256])
    args = parser.parse_args()

    model = textured_ellipsoid("bench_sphere", (0.05, 0.05, 0.05))
    K_roi = intrinsics(500.0, 500.0, 63.5, 63.5)  # a 10 cm object at 0.5 m spans ~100 of 128 px
    poses = random_poses(args.views, 0.5, seed=1)

    with Renderer() as probe:
        info = probe.info
    print(f"machine: {platform.node()} {platform.machine()}, {os.cpu_count()} CPUs, python {platform.python_version()}")
    print(f"GL: {info['GL_RENDERER']} | {info['GL_VENDOR']} | {info['GL_VERSION']}")
    print(f"LP_NUM_THREADS={os.environ.get('LP_NUM_THREADS', '(default: all CPUs)')}, load average {os.getloadavg()[0]:.2f}")
    print(f"mesh: {len(model.faces)} triangles, {len(model.vertices)} vertices, texture 512x512")
    print()

    print(f"128x128 RoIs, {args.views} views, best of {args.repeats}:")
    for per_draw in args.per_draw:
        with Renderer(max_views_per_draw=per_draw) as r:
            r.render_batch(model, K_roi, 128, poses[:8])  # upload, compile, allocate
            chunk = r.views_per_draw(128)
            times = time_best(lambda: r.render_batch(model, K_roi, 128, poses), args.repeats)
            rate(f"batched, {chunk} views/draw (asked {per_draw})", args.views, times)
    with Renderer() as r:
        few = poses[: args.single_views]
        r.render(K_roi, (128, 128), [(model, few[0])])

        def one_per_draw():
            for T in few:
                r.render(K_roi, (128, 128), [(model, T)])

        rate("one view per draw (render)", len(few), time_best(one_per_draw, args.repeats))
    with Renderer(cull_back_faces=False) as r:
        some = poses[: max(1, args.views // 4)]
        r.render_batch(model, K_roi, 128, some[:8])
        rate("batched, no back-face culling", len(some), time_best(lambda: r.render_batch(model, K_roi, 128, some), args.repeats))
    print()

    objects = [
        textured_ellipsoid("obj_a", (0.05, 0.05, 0.05), seed=1),
        textured_ellipsoid("obj_b", (0.03, 0.03, 0.09), seed=2),
        textured_ellipsoid("obj_c", (0.07, 0.04, 0.02), seed=3),
        textured_ellipsoid("obj_d", (0.04, 0.06, 0.05), seed=4),
        textured_ellipsoid("obj_e", (0.025, 0.025, 0.025), seed=5),
    ]
    K_frame = intrinsics(615.0, 615.0, 319.5, 239.5)  # RealSense-D415-like at 640x480
    frame_poses = [random_poses(args.frames, 0.6, seed=10 + i, spread=0.15) for i in range(len(objects))]
    with Renderer() as r:
        r.render(K_frame, (640, 480), [(m, p[0]) for m, p in zip(objects, frame_poses)])

        def frames():
            for k in range(args.frames):
                r.render(K_frame, (640, 480), [(m, p[k]) for m, p in zip(objects, frame_poses)])

        times = time_best(frames, args.repeats)
        triangles = sum(len(m.faces) for m in objects)
        print(f"640x480 frames, 5 objects ({triangles} triangles), best of {args.repeats}:")
        rate("frames", args.frames, times, unit="frames")
    print(f"\nload average at the end {os.getloadavg()[0]:.2f} (figures are only comparable on an idle machine)")


if __name__ == "__main__":
    main()
