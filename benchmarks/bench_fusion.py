"""Scene fusion's joint refinement: selfpose's own Levenberg–Marquardt against gtsam and scipy on the same problem.

    .venv/bin/python benchmarks/bench_fusion.py [--views 24] [--objects 3] [--repeats 3]

A static scene of catalog objects seen from ``--views`` cameras over 110° of
azimuth (depth rendered at the true cameras; forward kinematics off by 5 mm /
0.01 rad per view). Every object starts 6 mm / 1° off in the base frame. The
same depth points per (view, object) go to three solvers of the same energy
(the SDF residual of every point, Huber at 2 mm; each camera's own correction
under its FK prior: ``solve_scene(hand_eye=False)``, the model all three share):

- ``gtsam``: ``estimation.fusion.solve_scene``, what selfpose runs: a factor
  graph (gtsam's Pose3 per object and camera, a CustomFactor per (view,
  object) with the analytic Jacobians, a robust Huber noise model,
  PriorFactorPose3 on every camera), Levenberg–Marquardt;
- ``own``: the first version's hand-written Levenberg–Marquardt (normal
  equations built in numpy per block, the single-frame refinement's loop),
  kept below as the baseline;
- ``scipy``: ``scipy.optimize.least_squares`` (trust region, Huber loss, the
  analytic Jacobian) on the stacked increments.

Prints, per solver, the median time and the objects' ADD-S to the truth and
the cameras' translation error after it.
"""

from __future__ import annotations

import argparse
import time
from collections.abc import Mapping, Sequence

import numpy as np

from selfpose.estimation.fusion import FusionSettings, SceneFusion, SceneView, solve_scene
from selfpose.estimation.refine import apply_twist, damped_steps, huber, huber_weights
from selfpose.estimation.sdf import cached_sdf
from selfpose.evaluate.pose_error import add_s
from selfpose.geometry import intrinsics, invert, look_at, make_transform
from selfpose.machine import describe
from selfpose.objects.catalog import Catalog
from selfpose.render.renderer import Renderer
from selfpose.rotations import matrix_to_rotvec, rot_z, rotvec_to_matrix

K = intrinsics(600.0, 600.0, 319.5, 239.5)
SIZE = (640, 480)
PLACES = {"cracker_box": ([0.05, -0.02, 0.107], 0.4), "tomato_soup_can": ([-0.06, 0.05, 0.051], 1.1), "mustard_bottle": ([-0.02, -0.09, 0.095], 2.0)}


def make_problem(renderer, names, n_views, seed):
    catalog = Catalog()
    models = {n: catalog.get(n) for n in names}
    sdfs = {n: cached_sdf(models[n]) for n in names}
    truth = {n: make_transform(rot_z(PLACES[n][1]), PLACES[n][0]) for n in names}
    rng = np.random.default_rng(seed)
    views, true_cams = [], []
    for az in np.radians(np.linspace(0.0, 110.0, n_views)):
        eye = 0.6 * np.array([np.cos(az) * np.cos(0.7), np.sin(az) * np.cos(0.7), np.sin(0.7)])
        T_true = look_at(eye, np.array([0.0, 0.0, 0.06]), np.array([0.0, 0.0, 1.0]))
        out = renderer.render(K, SIZE, [(models[n], invert(T_true) @ truth[n]) for n in names])
        noise = make_transform(rotvec_to_matrix(rng.normal(0.0, 0.01 / np.sqrt(3), 3)), rng.normal(0.0, 0.005 / np.sqrt(3), 3))
        T_fk = T_true @ noise
        views.append(SceneView(out.depth, K, T_fk, {n: invert(T_fk) @ truth[n] for n in names}))
        true_cams.append(T_true)
    fusion = SceneFusion(models, sdfs, renderer)
    objects = {n: fusion.vote(n, views) for n in names}
    for n, o in objects.items():  # every object starts off by 6 mm and 1°
        o.T_base_obj = make_transform(rotvec_to_matrix(rng.normal(0, np.radians(1.0) / np.sqrt(3), 3)), rng.normal(0, 0.006 / np.sqrt(3), 3)) @ truth[n]
    T_cams = [v.T_base_cam.copy() for v in views]
    points = fusion.view_points(views, objects, T_cams)
    return models, sdfs, truth, true_cams, views, objects, points


def solve_own(points, T_obj, T_cam, sdfs, s):
    T_obj, T_cam = dict(T_obj), [T.copy() for T in T_cam]
    solve_hand_written(points, T_obj, T_cam, [T.copy() for T in T_cam], sorted({v for v, _ in points}), sdfs.__getitem__, s)
    return T_obj, T_cam


def solve_selfpose(points, T_obj, T_cam, sdfs, s):
    T_obj, T_cam = dict(T_obj), [T.copy() for T in T_cam]
    solve_scene(points, T_obj, T_cam, [T.copy() for T in T_cam], sorted({v for v, _ in points}), sdfs.__getitem__, s, hand_eye=False)
    return T_obj, T_cam


def solve_scipy(points, T_obj, T_cams, sdfs, s):
    from scipy.optimize import least_squares

    names = sorted(T_obj)
    cams = sorted({v for v, _ in points})
    col = {n: 6 * i for i, n in enumerate(names)}
    col.update({v: 6 * (len(names) + i) for i, v in enumerate(cams)})
    size = 6 * (len(names) + len(cams))
    prior = np.array([1 / s.hand_eye_sigma_rad] * 3 + [1 / s.hand_eye_sigma_m] * 3)

    def poses(z):
        To = {n: make_transform(rotvec_to_matrix(z[col[n]:col[n] + 3]), z[col[n] + 3:col[n] + 6]) @ T_obj[n] for n in names}
        Tc = {v: T_cams[v] @ make_transform(rotvec_to_matrix(z[col[v]:col[v] + 3]), z[col[v] + 3:col[v] + 6]) for v in cams}
        return To, Tc

    def fun(z):
        To, Tc = poses(z)
        out = []
        for (v, n), p in points.items():
            x = p @ Tc[v][:3, :3].T + Tc[v][:3, 3]
            out.append(sdfs[n].distance((x - To[n][:3, 3]) @ To[n][:3, :3]) / s.huber_m)
        out += [prior * np.concatenate([matrix_to_rotvec(rotvec_to_matrix(z[col[v]:col[v] + 3])), z[col[v] + 3:col[v] + 6]]) for v in cams]
        return np.concatenate(out)

    def jac(z):
        To, Tc = poses(z)
        rows = []
        for (v, n), p in points.items():
            x = p @ Tc[v][:3, :3].T + Tc[v][:3, 3]
            _, g = sdfs[n].query((x - To[n][:3, 3]) @ To[n][:3, :3])
            nb = g @ To[n][:3, :3].T
            nc = nb @ Tc[v][:3, :3]
            J = np.zeros((len(p), size))
            J[:, col[n]:col[n] + 6] = np.hstack([np.cross(nb, x), -nb]) / s.huber_m
            J[:, col[v]:col[v] + 6] = np.hstack([np.cross(p, nc), nc]) / s.huber_m
            rows.append(J)
        for v in cams:
            J = np.zeros((6, size))
            J[:, col[v]:col[v] + 6] = np.diag(prior)
            rows.append(J)
        return np.vstack(rows)

    z = least_squares(fun, np.zeros(size), jac=jac, loss="huber", f_scale=1.0, max_nfev=s.iterations * 4).x
    To, Tc = poses(z)
    out = [T.copy() for T in T_cams]
    for v in cams:
        out[v] = Tc[v]
    return To, out


def solve_hand_written(points: Mapping[tuple[int, str], np.ndarray], T_obj: dict[str, np.ndarray], T_cam: list[np.ndarray], T_fk: Sequence[np.ndarray],
                cams: Sequence[int], sdf_of, settings: FusionSettings = FusionSettings()) -> float:
    """The first version's solver, kept here as the baseline: Levenberg–Marquardt on the same energy, normal equations built in numpy per block; in place.

    ``points[(v, name)]`` (N, 3) are camera-frame depth points of ``name`` in view v;
    ``T_fk[v]`` the forward-kinematics camera pose the prior pulls toward; ``sdf_of(name)``
    the object's field. Objects perturb on the left in the base frame, cameras on the
    right in their own frame. Returns the final energy. A step is taken only if it lowers E.
    """
    s = settings
    names = sorted({n for _, n in points})
    col = {n: 6 * i for i, n in enumerate(names)}
    col.update({v: 6 * (len(names) + i) for i, v in enumerate(cams)})
    size = 6 * (len(names) + len(cams))
    c = s.huber_m
    prior = np.array([c / s.hand_eye_sigma_rad] * 3 + [c / s.hand_eye_sigma_m] * 3)

    def residuals(T_obj, T_cam):
        out = {}
        for (v, n), p in points.items():
            x = p @ T_cam[v][:3, :3].T + T_cam[v][:3, 3]  # base frame
            q = (x - T_obj[n][:3, 3]) @ T_obj[n][:3, :3]
            r, g = sdf_of(n).query(q)
            out[v, n] = (r, g, x)
        return out

    def camera_offsets(T_cam):
        return {v: _log(invert(T_fk[v]) @ T_cam[v]) for v in cams}

    def energy(res, offsets):
        data = sum(float(huber(r, c).sum()) for r, _, _ in res.values())
        return data + 0.5 * sum(float(((prior * d) ** 2).sum()) for d in offsets.values())

    res, offsets = residuals(T_obj, T_cam), camera_offsets(T_cam)
    E = energy(res, offsets)
    mu = 1e-3
    for _ in range(s.iterations):
        H = np.zeros((size, size))
        b = np.zeros(size)
        for (v, n), (r, g, x) in res.items():
            nb = g @ T_obj[n][:3, :3].T  # gradients in the base frame
            nc = nb @ T_cam[v][:3, :3]  # and in the camera frame
            p = points[v, n]
            J = np.hstack([np.cross(nb, x), -nb, np.cross(p, nc), nc])  # (N, 12): ∂r/∂(ω_o, v_o, ω_v, v_v)
            w = huber_weights(r, c)
            ix = np.r_[col[n]:col[n] + 6, col[v]:col[v] + 6]
            H[np.ix_(ix, ix)] += J.T @ (J * w[:, None])
            b[ix] += J.T @ (w * r)
        for v, d in offsets.items():
            k = slice(col[v], col[v] + 6)
            H[k, k] += np.diag(prior**2)
            b[k] += prior**2 * d
        taken = False
        for delta, mu_tried in damped_steps(H, b, mu):
            T_obj_new = {n: apply_twist(delta[col[n]:col[n] + 6], T_obj[n]) for n in names}
            T_cam_new = list(T_cam)
            for v in cams:
                T_cam_new[v] = T_cam[v] @ apply_twist(delta[col[v]:col[v] + 6], np.eye(4))
            res_new, off_new = residuals(T_obj_new, T_cam_new), camera_offsets(T_cam_new)
            E_new = energy(res_new, off_new)
            if E_new < E:
                T_obj.update(T_obj_new)
                T_cam[:] = T_cam_new
                res, offsets, E = res_new, off_new, E_new
                mu = max(mu_tried / 3, 1e-7)
                taken = True
                break
        if not taken or np.abs(delta).sum() < 1e-7:
            break
    return E


def _log(T: np.ndarray) -> np.ndarray:
    """(ω, t) of a small transform: its rotation vector and translation (the inverse of ``apply_twist(·, I)`` to first order)."""
    return np.concatenate([matrix_to_rotvec(T[:3, :3]), T[:3, 3]])


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--views", type=int, default=24)
    ap.add_argument("--objects", type=int, default=3)
    ap.add_argument("--repeats", type=int, default=3)
    args = ap.parse_args()
    print(f"machine: {describe()}")
    names = list(PLACES)[: args.objects]
    s = FusionSettings()
    solvers = {"gtsam": solve_selfpose, "own": solve_own, "scipy": solve_scipy}
    with Renderer() as renderer:
        models, sdfs, truth, true_cams, views, objects, points = make_problem(renderer, names, args.views, seed=0)
    start = {n: o.T_base_obj for n, o in objects.items()}
    print(f"{len(views)} views, {len(names)} objects, {sum(len(p) for p in points.values())} points")

    def report(label, To, Tc, seconds):
        adds = [add_s(To[n][:3, :3], To[n][:3, 3], truth[n][:3, :3], truth[n][:3, 3], models[n].vertices) * 1000 for n in names]
        cam = np.median([np.linalg.norm(C[:3, 3] - T[:3, 3]) * 1000 for C, T in zip(Tc, true_cams)])
        print(f"{label:>6}: {seconds:7.3f} s   ADD-S " + ", ".join(f"{n} {e:.2f} mm" for n, e in zip(names, adds)) + f"   cameras {cam:.2f} mm")

    report("start", start, [v.T_base_cam for v in views], 0.0)
    for label, solve in solvers.items():
        times = []
        for _ in range(args.repeats):
            t0 = time.perf_counter()
            To, Tc = solve(points, start, [v.T_base_cam for v in views], sdfs, s)
            times.append(time.perf_counter() - t0)
        report(label, To, Tc, float(np.median(times)))


if __name__ == "__main__":
    main()
