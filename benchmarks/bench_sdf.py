"""Signed distance libraries, measured for the SDF grids of pose refinement.

Run: ``python benchmarks/bench_sdf.py [--voxel 0.004] [--padding 0.02] [--repeats 2] [--cache DIR]``.

For every candidate that imports (trimesh, libigl, point-cloud-utils, open3d)
it reports, with negative meaning inside everywhere:

- the time to fill a grid over a YCB-sized object's bounding box plus padding
  (the catalog's mustard_bottle, and the same mesh subdivided once, which has
  the face count of a YCB ``google_16k`` scan);
- sign errors on meshes that are not watertight, whose true inside is known
  analytically: a subdivided box and a cylinder with a few faces deleted, and
  both with their whole bottom missing (as a scan of an object standing on a
  table is); "inside" points lie at least 20% of the extents from every face,
  "outside" points at least 5 mm from the solid;
- the largest |distance difference| to trimesh on 4,000 grid points of the
  watertight mesh, and how many of those points change sign (trimesh's
  closest point itself runs up to 0.02 mm long now and then: libigl and
  open3d agree with each other to 1e-8 m).

Not a test: it prints figures for choosing a library; the choice and its
figures are recorded in ``selfpose.estimation.sdf``. Timings are the best of
``--repeats`` runs with each library's default threading.
"""

from __future__ import annotations

import argparse
import os
import platform
import time
from collections.abc import Callable

import numpy as np
import trimesh

from selfpose.objects.catalog import Catalog

SignedDistance = Callable[[np.ndarray, np.ndarray, np.ndarray], np.ndarray]

OBJECT = "mustard_bottle"
HOLE_BOX_EXTENTS = (0.07, 0.16, 0.21)  # m, cracker-box class
HOLE_CYLINDER = (0.034, 0.102)  # radius, height in m: tomato-soup-can class
INSIDE_FRACTION = 0.6  # inside samples fill the central 60% of each extent
OUTSIDE_GAP = 0.005  # m between the solid and the outside samples
OUTSIDE_REACH = 0.03  # m beyond the bounding box that outside samples reach


def _trimesh(points, vertices, faces):
    mesh = trimesh.Trimesh(vertices, faces, process=False)
    return -trimesh.proximity.signed_distance(mesh, points)  # trimesh: positive inside


def candidates() -> dict[str, tuple[str, SignedDistance]]:
    """Name → (version, signed distance function (P, V, F) → (N,) negative inside) of every importable library."""
    out: dict[str, tuple[str, SignedDistance]] = {"trimesh (contains + closest point)": (trimesh.__version__, _trimesh)}
    try:
        from importlib.metadata import version

        import igl

        def igl_sd(kind):
            def run(points, vertices, faces):
                return igl.signed_distance(points, vertices, faces.astype(np.int64), sign_type=kind)[0]

            return run

        kinds = igl.SignedDistanceType
        ver = version("libigl")
        out["libigl winding number"] = (ver, igl_sd(kinds.SIGNED_DISTANCE_TYPE_WINDING_NUMBER))
        out["libigl fast winding number"] = (ver, igl_sd(kinds.SIGNED_DISTANCE_TYPE_FAST_WINDING_NUMBER))
        out["libigl pseudonormal"] = (ver, igl_sd(kinds.SIGNED_DISTANCE_TYPE_PSEUDONORMAL))
    except ImportError as e:
        print(f"libigl: not importable ({e})")
    try:
        from importlib.metadata import version

        import point_cloud_utils as pcu

        def pcu_sd(points, vertices, faces):
            return pcu.signed_distance_to_mesh(points, vertices, faces.astype(np.int32))[0]

        out["point-cloud-utils (fast winding number)"] = (version("point-cloud-utils"), pcu_sd)
    except ImportError as e:
        print(f"point-cloud-utils: not importable ({e})")
    try:
        import open3d as o3d

        def o3d_sd(nsamples):
            def run(points, vertices, faces):
                scene = o3d.t.geometry.RaycastingScene()
                scene.add_triangles(o3d.core.Tensor(vertices.astype(np.float32)), o3d.core.Tensor(faces.astype(np.uint32)))
                query = o3d.core.Tensor(points.astype(np.float32))
                return scene.compute_signed_distance(query, nsamples=nsamples).numpy().astype(np.float64)

            return run

        out["open3d ray parity, 1 ray"] = (o3d.__version__, o3d_sd(1))
        out["open3d ray parity, 9 rays"] = (o3d.__version__, o3d_sd(9))
    except ImportError as e:  # open3d 0.20's wheel links libusb-1.0, absent on a bare system
        print(f"open3d: not importable ({e})")
    return out


def grid_points(vertices: np.ndarray, voxel: float, padding: float) -> tuple[np.ndarray, tuple[int, int, int]]:
    """Voxel centres (N, 3) m over the bounding box grown by ``padding`` m, and the grid shape."""
    lo = vertices.min(0) - padding
    hi = vertices.max(0) + padding
    shape = tuple(int(n) for n in np.ceil((hi - lo) / voxel).astype(int) + 1)
    axes = [lo[i] + voxel * np.arange(shape[i]) for i in range(3)]
    return np.stack(np.meshgrid(*axes, indexing="ij"), -1).reshape(-1, 3), shape


def holed_meshes() -> dict[str, tuple[trimesh.Trimesh, Callable[[np.ndarray], np.ndarray]]]:
    """Name → (non-watertight mesh, signed distance of its intact solid) for the sign test."""
    box = trimesh.creation.box(extents=HOLE_BOX_EXTENTS).subdivide().subdivide().subdivide()
    half = np.asarray(HOLE_BOX_EXTENTS) / 2

    def box_sd(p):
        q = np.abs(p) - half
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)

    radius, height = HOLE_CYLINDER
    cyl = trimesh.creation.cylinder(radius=radius, height=height, sections=64)

    def cyl_sd(p):
        q = np.stack([np.linalg.norm(p[:, :2], axis=1) - radius, np.abs(p[:, 2]) - height / 2], 1)
        return np.linalg.norm(np.maximum(q, 0), axis=1) + np.minimum(q.max(1), 0)

    def drop(mesh, keep):
        return trimesh.Trimesh(mesh.vertices, mesh.faces[keep], process=False)

    def few_near(mesh, point, n):
        centres = mesh.triangles_center
        order = np.argsort(np.linalg.norm(centres - point, axis=1))
        keep = np.ones(len(mesh.faces), bool)
        keep[order[:n]] = False
        return keep

    def bottomless(mesh, zmin):
        return mesh.triangles_center[:, 2] > zmin + 1e-6

    side = np.array([half[0], 0.0, 0.0])
    return {
        "box, 6 faces cut": (drop(box, few_near(box, side, 6)), box_sd),
        "box, no bottom": (drop(box, bottomless(box, -half[2])), box_sd),
        "cylinder, 5 faces cut": (
            drop(cyl, few_near(cyl, np.array([radius, 0, 0]), 3) & few_near(cyl, np.array([0, 0.6 * radius, height / 2]), 2)),
            cyl_sd,
        ),
        "cylinder, no bottom": (drop(cyl, bottomless(cyl, -height / 2)), cyl_sd),
    }


def sign_samples(mesh: trimesh.Trimesh, true_sd, rng: np.random.Generator, n: int = 2000) -> tuple[np.ndarray, np.ndarray]:
    """(inside points (n, 3), outside points (m, 3)) m: well inside, and ≥ OUTSIDE_GAP outside the intact solid."""
    lo, hi = mesh.bounds
    centre, ext = (lo + hi) / 2, hi - lo
    inside = centre + (rng.random((n, 3)) - 0.5) * ext * INSIDE_FRACTION
    inside = inside[true_sd(inside) < 0]
    cand = rng.uniform(lo - OUTSIDE_REACH, hi + OUTSIDE_REACH, (4 * n, 3))
    outside = cand[true_sd(cand) > OUTSIDE_GAP][:n]
    return inside, outside


def best_time(fn: SignedDistance, points: np.ndarray, vertices: np.ndarray, faces: np.ndarray, repeats: int):
    """(best seconds over ``repeats`` runs, the last result) of ``fn(points, vertices, faces)``."""
    best, out = np.inf, None
    for _ in range(repeats):
        t0 = time.perf_counter()
        out = fn(points, vertices, faces)
        best = min(best, time.perf_counter() - t0)
    return best, out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--voxel", type=float, default=0.004, help="grid spacing, m")
    ap.add_argument("--padding", type=float, default=0.02, help="margin around the bounding box, m")
    ap.add_argument("--repeats", type=int, default=2)
    ap.add_argument("--cache", default=None, help="selfpose cache directory (catalog objects)")
    args = ap.parse_args()
    print(f"{platform.processor() or platform.machine()}, {os.cpu_count()} cores; voxel {args.voxel * 1000:g} mm, padding {args.padding * 1000:g} mm")

    libs = candidates()
    model = Catalog(args.cache).get(OBJECT)
    base = trimesh.Trimesh(model.vertices.astype(np.float64), model.faces, process=False)
    dense = base.subdivide()
    rng = np.random.default_rng(0)

    for label, mesh in ((f"{OBJECT}", base), (f"{OBJECT} subdivided", dense)):
        V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
        points, shape = grid_points(V, args.voxel, args.padding)
        check = rng.choice(len(points), size=min(4000, len(points)), replace=False)
        reference = _trimesh(points[check], V, F)
        print(f"\n{label}: {len(F)} faces, grid {shape[0]}x{shape[1]}x{shape[2]} = {len(points)} points")
        print(f"  {'library':42s} {'version':>8s} {'grid s':>8s} {'µs/pt':>7s} {'max |Δd| vs trimesh':>20s} {'sign flips':>10s}")
        for name, (ver, fn) in libs.items():
            if name.startswith("trimesh") and len(F) > 10000:
                # trimesh on the dense mesh: timed on a tenth of the grid, scaled
                sub = points[::10]
                t, _ = best_time(fn, sub, V, F, 1)
                t *= len(points) / len(sub)
                d = reference
            else:
                t, d_all = best_time(fn, points, V, F, 1 if name.startswith("trimesh") else args.repeats)
                d = d_all[check]
            diff = np.abs(d - reference).max()
            flips = int(np.sum(np.sign(d) != np.sign(reference)))
            print(f"  {name:42s} {ver:>8s} {t:8.3f} {t / len(points) * 1e6:7.2f} {diff * 1000:17.4f} mm {flips:10d}")

    print("\nsign errors on meshes with holes (inside points that come out ≥ 0 / outside points that come out ≤ 0):")
    holed = holed_meshes()
    print(f"  {'library':42s} " + " ".join(f"{k:>24s}" for k in holed))
    samples = {k: sign_samples(m, sd, rng) for k, (m, sd) in holed.items()}
    for name, (_, fn) in libs.items():
        cells = []
        for key, (mesh, _) in holed.items():
            inside, outside = samples[key]
            V, F = np.asarray(mesh.vertices, np.float64), np.asarray(mesh.faces, np.int64)
            d_in = fn(inside, V, F)
            d_out = fn(outside, V, F)
            cells.append(f"{int(np.sum(d_in >= 0)):>4d}/{len(inside)} {int(np.sum(d_out <= 0)):>4d}/{len(outside)}")
        print(f"  {name:42s} " + " ".join(f"{c:>24s}" for c in cells))


if __name__ == "__main__":
    main()
