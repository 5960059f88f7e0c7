"""Pose initialization on frames made by the system's renderer: PoseRBPF, SDF refinement, the gate, the loop.

The auto-encoders are tiny and briefly trained (32-px RoIs, a 15° grid), so
these tests check the estimation code on clean frames, not the networks'
accuracy (that is benchmarks/bench_estimation.py's job).
"""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from selfpose.estimation.evaluation import GateSettings, Verdict, evaluate_pose
from selfpose.estimation.pose import ObjectPose
from selfpose.estimation.rbpf import FilterSettings, PoseRBPF, smooth_rotations
from selfpose.estimation.refine import RefineSettings, object_points, refine_points, refine_pose
from selfpose.estimation.sdf import cached_sdf
from selfpose.evaluate.pose_error import add_s
from selfpose.geometry import intrinsics, make_transform, project
from selfpose.objects.catalog import Catalog
from selfpose.perception.codebook import build_codebook
from selfpose.perception.depth_codebook import build_depth_codebook
from selfpose.perception.models import load_autoencoder
from selfpose.perception.roi import CLEAN_LIGHTING, RoiCamera, roi_tensor
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.rotations import axis_angle, rot_x, rot_y, rotation_angle
from selfpose.train.autoencoder import train_autoencoder
from selfpose.train.profiles import AutoencoderTraining

# networks trained in the test: `make test-isa` runs these again on a second CPU code path
pytestmark = pytest.mark.trains_networks

K = intrinsics(320.0, 320.0, 159.5, 119.5)
SIZE = (320, 240)
RENDER_DEPTH = 0.5
GRID = RotationGrid(15.0)


@pytest.fixture(scope="module")
def renderer():
    from selfpose.render.renderer import Renderer

    r = Renderer()
    yield r
    r.release()


@pytest.fixture(scope="module")
def objects(renderer, tmp_path_factory):
    """name → (model, auto-encoder, codebook, depth codebook, RoI camera) for a textured box and a can."""
    from selfpose.perception.autoencoder import AutoencoderConfig

    # float32 on every CPU (the profiles' "auto" takes bfloat16 where the hardware has it: other weights, other modes)
    cfg = AutoencoderTraining(steps=400, batch_size=16, lr=3e-3, net=AutoencoderConfig(roi_size=32, code_dim=64, width=16), render_depth=RENDER_DEPTH, checkpoint_every=1000,
                              precision="fp32")
    catalog = Catalog()
    out = {}
    for name in ("cracker_box", "tomato_soup_can"):
        model = catalog.get(name)
        path = train_autoencoder(model, cfg, out_dir=tmp_path_factory.mktemp(name), progress=False, renderer=renderer)
        net, _ = load_autoencoder(path)
        camera = RoiCamera.for_object(model.diameter, 32, RENDER_DEPTH)
        book = build_codebook(model, net, GRID, RENDER_DEPTH, renderer=renderer)
        depth_book = build_depth_codebook(model, camera, GRID, cells=8, renderer=renderer)
        out[name] = (model, net, book, depth_book, camera)
    return out


def _pose(R, t):
    return make_transform(R, np.asarray(t, dtype=np.float64))


def _frame(renderer, items):
    """Render (model, T_cam_obj) items on a grey background: rgb, depth, per-item visible masks."""
    out = renderer.render(K, SIZE, items, CLEAN_LIGHTING, background=(90, 90, 90))
    return out.rgb, out.depth, [out.mask == i + 1 for i in range(len(items))]


TRUE = {
    "cracker_box": _pose(axis_angle(np.array([0.3, 1.0, 0.2]), 2.2) @ rot_x(0.4), [0.03, -0.02, 0.55]),
    "tomato_soup_can": _pose(rot_x(2.0) @ axis_angle(np.array([0.0, 0.0, 1.0]), 0.7), [-0.04, 0.03, 0.5]),
}


@pytest.mark.parametrize("name", ["cracker_box", "tomato_soup_can"])
@pytest.mark.parametrize("use_depth", [False, True])
def test_filter_and_refinement_recover_the_pose_on_a_rendered_frame(renderer, objects, name, use_depth):
    model, net, book, depth_book, camera = objects[name]
    T = TRUE[name]
    rgb, depth, (mask,) = _frame(renderer, [(model, T)])
    u, v = project(K, T[:3, 3][None])[0]
    f = PoseRBPF(net, book, camera, FilterSettings(particles=150, steps=3, use_depth=use_depth, seed=1), depth_codebook=depth_book, diameter=model.diameter)
    f.init_around((u + 6.0, v - 4.0), np.where(mask, depth, 0), fallback_z=0.5)  # a detection a few pixels off
    est = f.run(rgb, depth, K, mask)
    pts = model.vertices[:: max(1, len(model.vertices) // 500)]
    before = add_s(est.T_cam_obj[:3, :3], est.T_cam_obj[:3, 3], T[:3, :3], T[:3, 3], pts)
    assert before < 0.06  # the filter alone: within a grid cell; its depth, from the RoI's scale, is centimetres off
    sdf = cached_sdf(model)
    T_est = est.T_cam_obj
    for _ in range(2):  # refinement selects Ω_obj around the current estimate, twice
        ren = renderer.render(K, SIZE, [(model, T_est)], CLEAN_LIGHTING)
        T_est = refine_pose(sdf, depth, K, mask, T_est, ren.mask == 1, ren.depth).T_cam_obj
    after = add_s(T_est[:3, :3], T_est[:3, 3], T[:3, :3], T[:3, 3], pts)
    assert after < 0.01, f"ADD-S {after * 1000:.1f} mm after refinement ({before * 1000:.1f} mm before)"


def test_refinement_pulls_a_perturbed_pose_back_within_3_mm(renderer):
    model = Catalog().get("mustard_bottle")
    T = _pose(axis_angle(np.array([1.0, 0.2, 0.1]), 1.9), [0.01, 0.02, 0.5])
    rgb, depth, (mask,) = _frame(renderer, [(model, T)])
    # 2 cm and 10° off
    d = np.array([0.012, -0.011, 0.011])
    T0 = _pose(axis_angle(np.array([0.3, -0.5, 0.8]), np.radians(10.0)) @ T[:3, :3], T[:3, 3] + d / np.linalg.norm(d) * 0.02)
    sdf = cached_sdf(model)
    pts = model.vertices
    T_est = T0
    for _ in range(3):
        ren = renderer.render(K, SIZE, [(model, T_est)], CLEAN_LIGHTING)
        res = refine_points(sdf, object_points(depth, K, mask, ren.mask == 1, ren.depth, 0.02), T_est, RefineSettings(iterations=40))
        T_est = res.T_cam_obj
    assert res.points > 500 and res.iterations > 0
    assert np.linalg.norm(T_est[:3, 3] - T[:3, 3]) < 0.003
    assert add_s(T_est[:3, :3], T_est[:3, 3], T[:3, :3], T[:3, 3], pts) < 0.003
    assert res.residual_m < 0.002


def test_refinement_never_raises_the_energy_and_refuses_too_few_points():
    model = Catalog().get("tomato_soup_can")
    sdf = cached_sdf(model)
    T = _pose(np.eye(3), [0, 0, 0.5])
    few = refine_points(sdf, np.zeros((5, 3)) + [0, 0, 0.5], T)
    assert not few.converged and few.iterations == 0 and few.points == 5
    np.testing.assert_array_equal(few.T_cam_obj, T)


def test_the_gate_accepts_the_true_pose_and_rejects_a_turned_and_a_shifted_one(renderer, objects):
    model, net, _, _, camera = objects["cracker_box"]
    T = TRUE["cracker_box"]
    rgb, depth, (mask,) = _frame(renderer, [(model, T)])

    def verdict(T_est):
        ren = renderer.render(K, SIZE, [(model, T_est)], CLEAN_LIGHTING)
        return evaluate_pose(rgb, depth, K, mask, T_est, ren.rgb, ren.depth, ren.mask == 1, net, camera, GateSettings())

    good = verdict(T)
    assert good.accepted, good.reason
    assert good.similarity > 0.9 and good.depth_error_m < 0.002
    # 90° about the box's long axis (z): not a symmetry of a box with a front and a side
    turned = verdict(_pose(T[:3, :3] @ axis_angle(np.array([0, 0, 1.0]), np.pi / 2), T[:3, 3]))
    assert not turned.accepted
    shifted = verdict(_pose(T[:3, :3], T[:3, 3] + [0.05, 0, 0]))
    assert not shifted.accepted and shifted.reason


def test_the_gate_measures_where_depth_agrees_with_the_estimate_and_can_require_it(renderer, objects):
    model, net, _, _, camera = objects["cracker_box"]
    T = TRUE["cracker_box"]
    rgb, depth, (mask,) = _frame(renderer, [(model, T)])

    def verdict(T_est, settings):
        ren = renderer.render(K, SIZE, [(model, T_est)], CLEAN_LIGHTING)
        return evaluate_pose(rgb, depth, K, mask, T_est, ren.rgb, ren.depth, ren.mask == 1, net, camera, settings)

    lenient = GateSettings(max_depth_error_m=0.1, min_similarity=0.0)  # only the agreement can decide
    assert verdict(T, lenient).agreement > 0.9
    shifted = _pose(T[:3, :3], T[:3, 3] + [0.0, 0.03, 0.0])  # 3 cm down in the image: the silhouettes overlap, the depths mostly do not
    off = verdict(shifted, lenient)
    assert off.accepted and off.agreement < 0.3 and off.points >= lenient.min_points  # what the other numbers let through here
    strict = verdict(shifted, replace(lenient, min_agreement=0.4))
    assert not strict.accepted and strict.reason.startswith("depth agrees on") and strict.agreement == off.agreement
    assert verdict(T, replace(lenient, min_agreement=0.4)).accepted


def test_smoothing_keeps_distributions_normalised_and_wraps_azimuth():
    import torch

    shape = GRID.shape
    d = torch.zeros(2, GRID.size)
    d[0, np.ravel_multi_index((3, 0, 5), shape)] = 1.0  # azimuth 0: the blur reaches the last azimuth bin
    d[1] = 1.0 / GRID.size
    s = smooth_rotations(d, shape, 1)
    torch.testing.assert_close(s.sum(1), torch.ones(2))
    grid0 = s[0].reshape(shape)
    # one [1, 2, 1]/4 pass: a neighbour along one axis gets ¼·½·½ of the mass, on both sides of azimuth 0
    assert float(grid0[3, shape[1] - 1, 5]) == pytest.approx(1 / 16)
    torch.testing.assert_close(grid0[3, shape[1] - 1, 5], grid0[3, 1, 5])
    assert grid0[3, shape[1] // 2, 5] < 1e-6
    torch.testing.assert_close(s[1], d[1])


def test_resampling_blurs_each_parent_once_and_its_copies_share_the_result():
    """The blur is per distribution, so blurring a parent once gives exactly what blurring each of its copies does."""
    import torch

    f = PoseRBPF.__new__(PoseRBPF)  # only the resampling's state
    f.settings, f.grid = FilterSettings(rotation_blur_passes=1, seed=4), GRID
    f.rng = np.random.default_rng(4)
    gen = torch.Generator().manual_seed(4)
    f.rotations = torch.rand(40, GRID.size, generator=gen)
    f.rotations /= f.rotations.sum(1, keepdim=True)
    f.uvz = np.column_stack([np.arange(40.0), np.arange(40.0), np.full(40, 0.5)])
    w = np.random.default_rng(4).random(40) ** 6
    f.weights = w / w.sum()
    before = f.rotations.clone()
    rng_state = np.random.default_rng(4)
    idx = np.minimum(np.searchsorted(np.cumsum(f.weights), (rng_state.random() + np.arange(40)) / 40), 39)
    f._resample()
    assert len(np.unique(idx)) < 40  # some particles have copies
    np.testing.assert_array_equal(f._copies, idx)
    assert torch.equal(f.rotations, smooth_rotations(before[torch.from_numpy(idx)], GRID.shape, 1))



def test_blurring_in_chunks_gives_each_distribution_what_blurring_it_alone_gives(monkeypatch):
    """The blur runs ``STEP_CHUNK`` distributions at a time: rows of several chunks, and a last short one, come out as each alone."""
    import torch

    import selfpose.estimation.rbpf as rbpf

    monkeypatch.setattr(rbpf, "STEP_CHUNK", 3)
    gen = torch.Generator().manual_seed(7)
    d = torch.rand(8, GRID.size, generator=gen) ** 4
    d /= d.sum(1, keepdim=True)
    for passes, side in ((1, 0.25), (2, 0.15)):
        together = smooth_rotations(d, GRID.shape, passes, side)
        assert torch.equal(together, torch.cat([smooth_rotations(d[i : i + 1], GRID.shape, passes, side) for i in range(len(d))]))


@pytest.mark.parametrize("use_depth", [False, True])
def test_a_step_in_chunks_of_particles_gives_what_one_chunk_gives(renderer, objects, monkeypatch, use_depth):
    """Everything after the similarities is per particle: many chunks (one short) give the posterior, weights and estimate of one."""
    import torch

    import selfpose.estimation.rbpf as rbpf

    model, net, book, depth_book, camera = objects["cracker_box"]
    T = TRUE["cracker_box"]
    rgb, depth, (mask,) = _frame(renderer, [(model, T)])
    u, v = project(K, T[:3, 3][None])[0]
    runs = []
    for chunk in (1000, 7):
        monkeypatch.setattr(rbpf, "STEP_CHUNK", chunk)
        f = PoseRBPF(net, book, camera, FilterSettings(particles=40, use_depth=use_depth, seed=3), depth_codebook=depth_book, diameter=model.diameter)
        f.init_around((u, v), depth, fallback_z=0.5)
        steps = [f.step(rgb, depth, K, mask, resample=i < 2) for i in range(3)]  # RGB-D: the third on priors with mass on few cells (the sparse path)
        runs.append((steps, f.rotations, f.weights))
    (a, rot_a, w_a), (b, rot_b, w_b) = runs
    assert torch.equal(rot_a, rot_b) and np.array_equal(w_a, w_b)
    for x, y in zip(a, b):
        np.testing.assert_array_equal(x.T_cam_obj, y.T_cam_obj)


@pytest.mark.parametrize("use_depth", [False, True], ids=["rgb", "rgbd"])
def test_a_probe_is_a_step_of_one_particle_started_at_the_pose_and_leaves_the_filter_as_it_was(renderer, objects, use_depth):
    """PoseRBPF.probe gives exactly the estimate of a filter of one particle started at the pose (no spread) after one
    update, with the same rotation prior; the probed filter's particles, distributions, weights and score are untouched."""
    import torch

    model, net, book, depth_book, camera = objects["cracker_box"]
    T = TRUE["cracker_box"]
    rgb, depth, (mask,) = _frame(renderer, [(model, T)])
    settings = FilterSettings(particles=40, use_depth=use_depth, seed=3)
    f = PoseRBPF(net, book, camera, settings, depth_codebook=depth_book, diameter=model.diameter)
    f.init_at(T, K, spread_px=3.0, spread_m=0.005)
    f.step(rgb, depth, K, mask)
    before = (f.uvz.copy(), f.rotations.clone(), f.weights.copy(), f._copies.copy(), f.last_score)
    turned = T @ _pose(axis_angle([0.3, 1.0, 0.2], np.radians(25.0)), [0.0, 0.0, 0.0])
    got = f.probe(turned, rgb, depth, K, mask, rotation_sigma_rad=0.2)
    np.testing.assert_array_equal(f.uvz, before[0])
    assert torch.equal(f.rotations, before[1]) and np.array_equal(f.weights, before[2]) and np.array_equal(f._copies, before[3])
    assert f.last_score == before[4]
    one = PoseRBPF(net, book, camera, settings, depth_codebook=depth_book, diameter=model.diameter)
    one.init_at(turned, K, n=1, spread_px=0.0, spread_m=0.0, rotation_sigma_rad=0.2)
    want = one.step(rgb, depth, K, mask, resample=False)
    np.testing.assert_allclose(got.T_cam_obj, want.T_cam_obj, atol=1e-9)
    np.testing.assert_allclose(got.T_cam_obj[:3, 3], turned[:3, 3], atol=1e-9)  # the pose's own translation


# -- the initialization loop -------------------------------------------------------------------


@pytest.fixture(scope="module")
def perception(objects):
    """A PerceptionModels of the two test objects; segmentation is replaced per test by a stub (see _stub)."""
    from selfpose.perception.models import PerceptionModels
    from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig

    names = list(objects)
    return PerceptionModels(
        classes=names,
        models={n: objects[n][0] for n in names},
        segmentation=SegmentationNet(SegmentationNetConfig(num_classes=len(names), width=4, stages=2)),
        autoencoders={n: objects[n][1] for n in names},
        codebooks={n: objects[n][2] for n in names},
        image_size=SIZE,
        render_depth=RENDER_DEPTH,
    )


def _stub(perception, masks: dict[str, np.ndarray], depth):
    """A detector that returns the given masks as detections (tests only: the pipeline's own comes from the network)."""
    from selfpose.perception.detector import FrameSegmentation
    from selfpose.perception.hough import Detection

    def detect(rgb, depth_image=None, seeds=None):  # seeds: the real detector's voting hint, nothing to vote here
        labels = np.zeros(depth.shape, np.int64)
        dets = []
        for name, m in masks.items():
            label = perception.label(name)
            labels[m] = label
            vs, us = np.nonzero(m)
            dets.append(Detection(label, (float(us.mean()), float(vs.mean())), (int(us.min()), int(vs.min()), int(us.max()), int(vs.max())), 1.0, m, float(np.median(depth[m])), int(m.sum())))
        return FrameSegmentation(labels=labels, detections=dets)

    return detect


def _initializer(perception, renderer, **settings):
    from selfpose.estimation.initialization import InitSettings, PoseInitializer

    base = InitSettings(filter=FilterSettings(particles=120, steps=3, seed=2))
    from dataclasses import replace

    return PoseInitializer(perception, replace(base, **settings), renderer=renderer)


def test_the_loop_accepts_good_poses_of_both_objects_rendered_together(renderer, objects, perception):
    T_box = _pose(TRUE["cracker_box"][:3, :3], [0.06, 0.0, 0.6])
    T_can = _pose(TRUE["tomato_soup_can"][:3, :3], [-0.06, 0.02, 0.5])
    rgb, depth, (m_box, m_can) = _frame(renderer, [(objects["cracker_box"][0], T_box), (objects["tomato_soup_can"][0], T_can)])
    init = _initializer(perception, renderer)
    init.detector = _stub(perception, {"cracker_box": m_box, "tomato_soup_can": m_can}, depth)
    messages = []
    results = init(rgb, depth, K, ["cracker_box", "tomato_soup_can"], progress=lambda n, m: messages.append((n, m)))
    assert [r.name for r in results] == ["cracker_box", "tomato_soup_can"]
    for r, T in zip(results, (T_box, T_can)):
        assert r.accepted, r.verdict.reason
        model = perception.models[r.name]
        assert add_s(r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], T[:3, :3], T[:3, 3], model.vertices) < 0.01
        assert r.times["filter"] > 0 and r.times["refinement"] > 0 and r.times["evaluation"] > 0
    assert any(m == "accepted" for _, m in messages)


def test_an_object_out_of_view_fails_with_a_reason_and_the_other_is_still_found(renderer, objects, perception):
    T_box = _pose(TRUE["cracker_box"][:3, :3], [0.0, 0.0, 0.6])
    rgb, depth, (m_box,) = _frame(renderer, [(objects["cracker_box"][0], T_box)])
    init = _initializer(perception, renderer, max_attempts=2)
    init.detector = _stub(perception, {"cracker_box": m_box}, depth)
    box, can = init(rgb, depth, K, ["cracker_box", "tomato_soup_can"])
    assert box.accepted, box.verdict.reason
    assert not can.accepted and can.verdict.reason
    assert can.method == "global"


def test_a_budget_of_its_own_ends_one_objects_attempts_and_leaves_the_others(renderer, objects, perception):
    """Colour made useless, so both objects try again (``shape_attempts``); the can's budget of its own ends it after one attempt."""
    from selfpose.estimation.evaluation import GateSettings

    T_box = _pose(TRUE["cracker_box"][:3, :3], [0.06, 0.0, 0.6])
    T_can = _pose(TRUE["tomato_soup_can"][:3, :3], [-0.06, 0.02, 0.5])
    rgb, depth, (m_box, m_can) = _frame(renderer, [(objects["cracker_box"][0], T_box), (objects["tomato_soup_can"][0], T_can)])
    init = _initializer(perception, renderer, gate=GateSettings(min_similarity=1.01))
    init.detector = _stub(perception, {"cracker_box": m_box, "tomato_soup_can": m_can}, depth)
    names = ["cracker_box", "tomato_soup_can"]
    box, can = init(rgb, depth, K, names)
    assert box.attempts == can.attempts == init.settings.shape_attempts > 1  # the settings' budget (45 s) for both
    box, can = init(rgb, depth, K, names, budgets={"tomato_soup_can": 1e-6})
    assert can.attempts == 1 and box.attempts == init.settings.shape_attempts


def test_degenerate_frames_give_failed_verdicts_or_one_line_errors(renderer, objects, perception):
    T_box = _pose(TRUE["cracker_box"][:3, :3], [0.0, 0.0, 0.6])
    rgb, depth, (m_box,) = _frame(renderer, [(objects["cracker_box"][0], T_box)])
    init = _initializer(perception, renderer, max_attempts=1)
    init.detector = _stub(perception, {"cracker_box": m_box}, depth)
    with pytest.raises(ValueError, match="unknown object 'spoon'"):
        init(rgb, depth, K, ["cracker_box", "spoon"])
    # no depth at all
    (r,) = init(rgb, np.zeros_like(depth), K, ["cracker_box"])
    assert not r.accepted and "depth" in r.verdict.reason
    # an all-black image: the RoIs are black, nothing to compare
    (r,) = init(np.zeros_like(rgb), depth, K, ["cracker_box"])
    assert not r.accepted and "empty" in r.verdict.reason
    with pytest.raises(ValueError, match="rgb must be"):
        init(rgb[..., 0], depth, K, ["cracker_box"])
    assert init(rgb, depth, K, []) == []


def test_filter_runs_answer_a_repeated_run_with_the_same_pose_and_its_seconds(renderer, objects, perception):
    """Shared runs: a global search is the same whatever ``particles`` says; the same request again runs no filter at all."""
    from selfpose.estimation.initialization import FilterRuns, InitSettings, PoseInitializer

    T_box = _pose(TRUE["cracker_box"][:3, :3], [0.06, 0.0, 0.6])
    T_can = _pose(TRUE["tomato_soup_can"][:3, :3], [-0.06, 0.02, 0.5])
    rgb, depth, (m_box, _) = _frame(renderer, [(objects["cracker_box"][0], T_box), (objects["tomato_soup_can"][0], T_can)])  # the can not detected
    runs = FilterRuns(perception)

    def initialize(particles, shared):
        f = FilterSettings(particles=particles, steps=3, seed=2, global_particles=200, global_steps=3)
        init = PoseInitializer(perception, InitSettings(filter=f, max_attempts=2), renderer=renderer, runs=shared)
        init.detector = _stub(perception, {"cracker_box": m_box}, depth)
        return init(rgb, depth, K, ["cracker_box", "tomato_soup_can"])

    box, can = initialize(120, runs)
    assert can.method == "global" and can.T_cam_obj is not None and len(runs) == box.attempts + can.attempts and runs.answered == 0
    fewer_box, fewer_can = initialize(60, runs)  # the box's runs are new, the can's global ones answered
    assert runs.answered == can.attempts and len(runs) == box.attempts + can.attempts + fewer_box.attempts
    np.testing.assert_array_equal(fewer_can.T_cam_obj, can.T_cam_obj)
    assert fewer_can.times["filter"] == can.times["filter"] > 0  # the seconds the runs took when they ran
    alone_box, alone_can = initialize(60, None)  # the same request without shared runs: the same poses
    np.testing.assert_array_equal(alone_can.T_cam_obj, can.T_cam_obj)
    np.testing.assert_array_equal(alone_box.T_cam_obj, fewer_box.T_cam_obj)
    before = runs.answered
    again_box, again_can = initialize(120, runs)
    assert runs.answered == before + again_box.attempts + again_can.attempts
    for a, b in ((again_box, box), (again_can, can)):
        np.testing.assert_array_equal(a.T_cam_obj, b.T_cam_obj)
        assert a.verdict.reason == b.verdict.reason and a.times["filter"] == b.times["filter"]
    other = replace(perception, autoencoders=dict(perception.autoencoders))
    with pytest.raises(ValueError, match="another set of networks"):
        PoseInitializer(other, renderer=renderer, runs=runs)


def test_intersection_share_sees_two_objects_in_one_place():
    from selfpose.estimation.evaluation import interior_points, intersection_share

    box, can = Catalog().get("cracker_box"), Catalog().get("tomato_soup_can")
    sdf_box, sdf_can = cached_sdf(box), cached_sdf(can)
    inner_box, inner_can = interior_points(sdf_box), interior_points(sdf_can)
    assert np.all(sdf_box.distance(inner_box) < 0)
    T = _pose(np.eye(3), [0.0, 0.0, 0.6])
    # the box shifted by 3 cm along its 16.4 cm side: about half of it lies over 1 cm deep inside the other
    assert intersection_share(inner_box, _pose(np.eye(3), [0.0, 0.03, 0.6]), sdf_box, T, 0.01) > 0.3
    # a can standing 2 mm clear of the box's +x face (7.2 cm thick box, can radius 3.4 cm): nothing
    assert intersection_share(inner_can, _pose(np.eye(3), [0.036 + 0.034 + 0.002, 0.0, 0.6]), sdf_box, T, 0.01) == 0.0
    # the can pushed 3 cm into the box
    assert intersection_share(inner_can, _pose(np.eye(3), [0.036 + 0.034 - 0.03, 0.0, 0.6]), sdf_box, T, 0.01) > 0.1


def _two_object_sweep(renderer, perception):
    """The sweep scene of the tracking tests: a box and a can on the base frame's origin, a camera at ``camera(azimuth°)``, ``frame(T_base_cam)``."""
    from selfpose.geometry import invert, look_at

    T_base_obj = {
        "cracker_box": _pose(TRUE["cracker_box"][:3, :3], [0.06, 0.0, 0.0]),
        "tomato_soup_can": _pose(TRUE["tomato_soup_can"][:3, :3], [-0.05, 0.03, 0.0]),
    }

    def camera(azimuth_deg):
        a = np.radians(azimuth_deg)
        eye = 0.55 * np.array([np.cos(a) * np.cos(0.9), np.sin(a) * np.cos(0.9), np.sin(0.9)])
        return look_at(eye, np.zeros(3), np.array([0.0, 0.0, 1.0]))

    def frame(T_base_cam):
        items = [(perception.models[n], invert(T_base_cam) @ T) for n, T in T_base_obj.items()]
        rgb, depth, masks = _frame(renderer, items)
        return rgb, depth, dict(zip(T_base_obj, masks)), {n: T for n, (_, T) in zip(T_base_obj, items)}

    return list(T_base_obj), camera, frame


def _started_sweep(renderer, perception):
    """The sweep scene, an initializer, and both objects verified at azimuth 0: (names, camera, frame, init, start).

    The tracks start from the true poses, refined and passed by the gate: what is tested is
    how the tracker follows verified poses; how well the test's small networks initialize
    differs by CPU (on an AVX-512 CPU the gate passed a can 35 mm off), and is tested apart.
    """
    names, camera, frame = _two_object_sweep(renderer, perception)
    init = _initializer(perception, renderer)
    rgb, depth, masks, truth = frame(camera(0.0))
    init.detector = _stub(perception, masks, depth)
    start = {n: ObjectPose(n, truth[n].copy(), Verdict.failed("not evaluated"), method="global") for n in names}
    init.verifier.verify(names, start, rgb, depth, K, {n: (None, masks[n]) for n in names})
    assert all(p.accepted for p in start.values()), [p.verdict.reason for p in start.values()]
    return names, camera, frame, init, list(start.values())


def test_the_posterior_on_the_cells_with_prior_mass_gives_the_dense_posterior_s_estimate(renderer, objects, perception):
    """Tracking's filter computes the likelihood only where the prior has mass; on a fixed sweep its estimates match the dense ones.

    Tolerance: 1 mm and 1°. The two filters draw the same noise; the weights differ by the
    mass below the floor (at most 10⁻⁹ of the peak per cell), so resampling may pick a
    neighbouring particle now and then.
    """
    from selfpose.estimation.tracking import TrackSettings
    from selfpose.geometry import invert

    names, camera, frame = _two_object_sweep(renderer, perception)
    init = _initializer(perception, renderer)
    base = replace(init.settings.filter, particles=100, rotation_blur_passes=0, seed=5)
    noise = TrackSettings()
    rgb, depth, masks, truth = frame(camera(0.0))
    for n in names:
        sparse, dense = (init.make_filter(n, seed=5, settings=replace(base, prior_floor=f)) for f in (1e-9, 0.0))
        for f in (sparse, dense):
            f.init_at(truth[n], K, spread_px=3.0, spread_m=0.005)
        T_prev, restricted = camera(0.0), []
        for i in range(1, 7):
            T_base_cam = camera(4.0 * i)
            rgb, depth, masks, truth = frame(T_base_cam)
            estimates = []
            for f in (sparse, dense):
                f.move(invert(T_base_cam) @ T_prev, K, noise.translation_noise_m, noise.rotation_noise_rad)
                if f is sparse:
                    cells = f._cells_with_mass()
                    restricted.append(cells is not None)  # fewer than half the cells (here 7-28%)
                estimates.append(f.step(rgb, depth, K, masks[n]).T_cam_obj)
            T_prev = T_base_cam
            a, b = estimates
            assert np.linalg.norm(a[:3, 3] - b[:3, 3]) < 0.001, f"{n}, frame {i}"
            assert np.degrees(rotation_angle(a[:3, :3], b[:3, :3])) < 1.0, f"{n}, frame {i}"
        assert all(restricted)  # the cheap path was the one taken


@pytest.mark.parametrize("carried_first", [False, True], ids=["filter_every_frame", "carried_first"])
def test_a_tracked_sweep_keeps_both_objects_within_2_cm(renderer, objects, perception, carried_first):
    """The camera circles a two-object scene; forward kinematics (here: exact) moves the particles and the verified poses, the filter follows.

    Both orders: the filter steps every frame and competes with the carried poses, or (as
    collection tracks) the carried poses are checked first and the filter runs only where one fails.
    """
    from selfpose.estimation.tracking import PoseTracker, TrackSettings

    names, camera, frame, init, start = _started_sweep(renderer, perception)
    T0 = camera(0.0)
    tracker = PoseTracker(init, TrackSettings(particles=80, carried_first=carried_first), seed=3)
    tracker.start(start, K, T0)
    saved = 0
    for i in range(1, 7):
        T_base_cam = camera(4.0 * i)  # 4° of azimuth per frame: about 3 cm of camera travel
        rgb, depth, masks, truth = frame(T_base_cam)
        init.detector = _stub(perception, masks, depth)
        out = tracker.update(rgb, depth, K, T_base_cam)
        saved += out.all_accepted
        for n in names:
            p, T = out.poses[n], truth[n]
            assert p.T_cam_obj is not None
            err = add_s(p.T_cam_obj[:3, :3], p.T_cam_obj[:3, 3], T[:3, :3], T[:3, 3], perception.models[n].vertices)
            assert err < 0.02, f"frame {i}, {n}: ADD-S {err * 1000:.1f} mm"
        if not carried_first:
            assert out.times["filter"] > 0 and out.times["motion"] > 0
        else:  # no filter step only where the carried pose passed (and was not challenged)
            assert all(n in out.carried and out.poses[n].verdict.shape for n in names if out.poses[n].T_filter is None)
    assert saved >= 4  # most frames verified for both objects


def test_a_filter_step_that_jumps_away_cannot_throw_away_a_verified_pose(renderer, objects, perception, monkeypatch):
    """The box's filter is forced 8 cm off and turned 90° on one frame; the carried verified pose wins, the particles follow it.

    The same jump with the carried pose switched off loses the box (the control
    shows the forced jump does what it should); a track whose filter is gone is
    found again at its carried pose.
    """
    from selfpose.estimation.rbpf import FilterEstimate
    from selfpose.estimation.tracking import PoseTracker, TrackSettings

    names, camera, frame, init, start = _started_sweep(renderer, perception)

    step = PoseRBPF.step
    jump = _pose(rot_x(np.pi / 2), [0.08, 0.0, 0.0])

    def jumped(self, *args, **kwargs):
        est = step(self, *args, **kwargs)
        if self.diameter == perception.models["cracker_box"].diameter:
            return FilterEstimate(est.T_cam_obj @ jump, est.uvz, est.score, est.spread_px)
        return est

    def err(n, p, T):
        return add_s(p.T_cam_obj[:3, :3], p.T_cam_obj[:3, 3], T[:3, :3], T[:3, 3], perception.models[n].vertices)

    rgb, depth, masks, truth = frame(camera(4.0))
    outs = {}
    for carry in (True, False):
        tracker = PoseTracker(init, TrackSettings(particles=60, carry_verified=carry, carried_first=False), seed=3)
        tracker.start(start, K, camera(0.0))
        init.detector = _stub(perception, masks, depth)
        with monkeypatch.context() as m:
            m.setattr(PoseRBPF, "step", jumped)
            outs[carry] = tracker.update(rgb, depth, K, camera(4.0))
        if carry:
            kept = tracker
    box_lost = outs[False].poses["cracker_box"]
    assert not box_lost.accepted or err("cracker_box", box_lost, truth["cracker_box"]) > 0.02  # the jump alone loses the box
    box = outs[True].poses["cracker_box"]
    assert "cracker_box" in outs[True].carried and box.accepted, box.verdict.reason
    assert err("cracker_box", box, truth["cracker_box"]) < 0.01
    # the particles followed the winner: the next, unforced filter estimate is near the truth again
    kept.tracks["tomato_soup_can"].filter = None  # and a track whose filter is gone comes back at its carried pose
    rgb, depth, masks, truth = frame(camera(8.0))
    init.detector = _stub(perception, masks, depth)
    out = kept.update(rgb, depth, K, camera(8.0))
    T_filter = out.poses["cracker_box"].T_filter
    assert np.linalg.norm(T_filter[:3, 3] - truth["cracker_box"][:3, 3]) < 0.02
    can = out.poses["tomato_soup_can"]
    assert can.accepted and "tomato_soup_can" in out.carried and kept.tracks["tomato_soup_can"].filter is not None
    assert err("tomato_soup_can", can, truth["tomato_soup_can"]) < 0.01


def test_carried_first_runs_the_filter_only_for_an_object_whose_carried_pose_fails(renderer, objects, perception):
    """The box's carried pose is moved 30 cm away, off the table's objects: it fails, the box's filter steps and finds it.

    On the next frames an object whose carried pose passes keeps it without a filter
    step (no filter estimate), except on every 4th such frame in a row, when the filter
    challenges it; one whose carried pose fails gets the filter's.
    """
    from selfpose.estimation.tracking import PoseTracker, TrackSettings

    names, camera, frame, init, start = _started_sweep(renderer, perception)
    tracker = PoseTracker(init, TrackSettings(particles=80, challenge_probe_deg=None), seed=3)  # every challenge steps the filter
    tracker.start(start, K, camera(0.0))
    tracker.tracks["cracker_box"].T_base_obj = _pose(np.eye(3), [0.0, 0.3, 0.0]) @ tracker.tracks["cracker_box"].T_base_obj
    rgb, depth, masks, truth = frame(camera(4.0))
    init.detector = _stub(perception, masks, depth)
    out = tracker.update(rgb, depth, K, camera(4.0))
    box = out.poses["cracker_box"]
    assert box.T_filter is not None and "cracker_box" not in out.carried and box.accepted, box.verdict.reason
    assert add_s(box.T_cam_obj[:3, :3], box.T_cam_obj[:3, 3], truth["cracker_box"][:3, :3], truth["cracker_box"][:3, 3], perception.models["cracker_box"].vertices) < 0.01
    assert out.times["filter"] > 0 and out.times["motion"] > 0
    stepped = {n: [] for n in names}  # per frame after the first: whether the object's filter stepped
    for i in range(2, 10):
        rgb, depth, masks, truth = frame(camera(4.0 * i))
        init.detector = _stub(perception, masks, depth)
        kept_before = {n: tr.unchallenged for n, tr in tracker.tracks.items()}
        out = tracker.update(rgb, depth, K, camera(4.0 * i))
        for n, p in out.poses.items():
            stepped[n].append(p.T_filter is not None)
            if p.T_filter is None:  # no filter step: the carried pose passed first (at least its shape check) and stays
                assert n in out.carried and p.verdict.shape and kept_before[n] + 1 < tracker.settings.challenge_every
    # the box's verified pose is carried again: its filter is skipped, but challenged every 4th frame in a row
    assert stepped["cracker_box"].count(False) >= 4 and any(stepped["cracker_box"][k] for k in range(3, 8))


def test_a_challenging_filter_starts_around_the_carried_pose_in_this_camera_without_a_motion_update(renderer, objects, perception, monkeypatch):
    """A filter skipped while its carried pose held starts, when it challenges, around that pose as forward kinematics
    brings it into the new camera (one motion update's spread added), and its rotation grid is not shifted."""
    from selfpose.estimation.rbpf import PoseRBPF
    from selfpose.estimation.tracking import PoseTracker, TrackSettings
    from selfpose.geometry import invert

    names, camera, frame, init, start = _started_sweep(renderer, perception)
    starts, moves = [], []
    init_at, move = PoseRBPF.init_at, PoseRBPF.move
    monkeypatch.setattr(PoseRBPF, "init_at", lambda self, T, *a, **k: starts.append((T.copy(), k)) or init_at(self, T, *a, **k))
    monkeypatch.setattr(PoseRBPF, "move", lambda self, *a, **k: moves.append(1) or move(self, *a, **k))
    settings = TrackSettings(particles=60, challenge_every=2, challenge_probe_deg=None)  # every challenge steps the filter
    tracker = PoseTracker(init, settings, seed=3)
    tracker.start(start, K, camera(0.0))
    challenged = 0
    for i in range(1, 5):
        rgb, depth, masks, _ = frame(camera(4.0 * i))
        init.detector = _stub(perception, masks, depth)
        carried = {n: tr.carried.copy() for n, tr in tracker.tracks.items()}
        restarting = {n for n, tr in tracker.tracks.items() if tr.restart is not None}
        starts.clear(), moves.clear()
        out = tracker.update(rgb, depth, K, camera(4.0 * i))
        stepped = [n for n, p in out.poses.items() if p.T_filter is not None]
        if stepped and set(stepped) <= restarting:
            challenged += 1
            assert not moves and len(starts) == len(stepped)
            expected = [invert(camera(4.0 * i)) @ carried[n] for n in stepped]
            for (T, kwargs), want in zip(starts, expected):
                np.testing.assert_allclose(T, want, atol=1e-9)
                assert kwargs["spread_m"] > settings.start_spread_m and kwargs["rotation_sigma_rad"] > tracker.tracks[stepped[0]].filter.grid.step
    assert challenged >= 1


def test_a_challenge_steps_the_filter_only_where_its_probe_finds_another_rotation(renderer, objects, perception, monkeypatch):
    """On a challenge frame each held object is probed first (PoseRBPF.probe at its carried pose, the rotation prior its
    challenging filter would start with): within ``challenge_probe_deg`` the carried pose stands without a filter step and
    counts as challenged; the box's probe forced 40° away, its filter steps and competes. (The probes are forced: the
    test's networks decide nothing here.)"""
    from selfpose.estimation.rbpf import FilterEstimate
    from selfpose.estimation.tracking import PoseTracker, TrackSettings

    names, camera, frame, init, start = _started_sweep(renderer, perception)
    probe, probed = PoseRBPF.probe, []

    def forced(self, T, *args, **kwargs):
        est = probe(self, T, *args, **kwargs)
        probed.append((self.diameter, kwargs["rotation_sigma_rad"]))
        turn = rot_x(np.radians(40.0)) if self.diameter == perception.models["cracker_box"].diameter else np.eye(3)
        return FilterEstimate(T @ _pose(turn, [0.0, 0.0, 0.0]), est.uvz, est.score, est.spread_px)  # the can's probe agrees

    monkeypatch.setattr(PoseRBPF, "probe", forced)
    settings = TrackSettings(particles=60, challenge_every=2)
    tracker = PoseTracker(init, settings, seed=3)
    tracker.start(start, K, camera(0.0))
    frames = []
    for i in range(1, 6):
        rgb, depth, masks, _ = frame(camera(4.0 * i))
        init.detector = _stub(perception, masks, depth)
        due = {n for n, tr in tracker.tracks.items() if tr.unchallenged + 1 >= settings.challenge_every}
        probed.clear()
        out = tracker.update(rgb, depth, K, camera(4.0 * i))
        frames.append((due, {n for n, p in out.poses.items() if p.T_filter is not None}, len(probed)))
        for n in due & set(out.carried) - {"cracker_box"}:  # the can's probe agreed: no filter step, challenged afresh
            assert out.poses[n].T_filter is None and tracker.tracks[n].unchallenged == 0
    challenge_frames = [(due, stepped, k) for due, stepped, k in frames if due]
    assert challenge_frames
    for due, stepped, k in challenge_frames:
        assert k == len(due)  # every due object probed once
        assert ("cracker_box" in stepped) == ("cracker_box" in due)  # the forced disagreement steps the box's filter
        assert "tomato_soup_can" not in stepped or "tomato_soup_can" not in due
    sigma = float(np.hypot(GRID.step, settings.rotation_noise_rad))
    assert all(abs(s - sigma) < 1e-12 for _, s in probed)  # the prior the challenging filter starts with (_catch_up)


def test_carried_poses_are_refined_on_fewer_points_to_a_looser_step_and_fresh_ones_as_the_verifier_does(renderer, objects, perception, monkeypatch):
    """The carried poses' refinement takes TrackSettings' carried_refine_points and carried_refine_tolerance; the filter's poses the verifier's settings."""
    import selfpose.estimation.verifier as verifier_module
    from selfpose.estimation.tracking import PoseTracker, TrackSettings

    names, camera, frame, init, start = _started_sweep(renderer, perception)
    calls = []
    real = verifier_module.refine_pose

    def spy(sdf, depth, K, predicted, T, rendered_mask, rendered_depth, settings):
        calls.append((settings.max_points, settings.tolerance))
        return real(sdf, depth, K, predicted, T, rendered_mask, rendered_depth, settings)

    monkeypatch.setattr(verifier_module, "refine_pose", spy)
    settings = TrackSettings(particles=80, carried_refine_points=400, carried_refine_tolerance=1e-4)
    tracker = PoseTracker(init, settings, seed=3)
    tracker.start(start, K, camera(0.0))
    tracker.tracks["cracker_box"].T_base_obj = _pose(np.eye(3), [0.0, 0.3, 0.0]) @ tracker.tracks["cracker_box"].T_base_obj  # fails: the filter steps
    rgb, depth, masks, _ = frame(camera(4.0))
    init.detector = _stub(perception, masks, depth)
    out = tracker.update(rgb, depth, K, camera(4.0))
    assert out.poses["cracker_box"].T_filter is not None
    fresh = (init.verifier.refine_settings.max_points, init.verifier.refine_settings.tolerance)
    assert fresh == (3000, 1e-6)
    # first both carried poses (one round each), then each filter pose (the box's, and the can's if its carried pose failed) in the verifier's rounds
    stepped = [n for n, p in out.poses.items() if p.T_filter is not None]
    assert calls[:2] == [(400, 1e-4)] * 2 and calls[2:] == [fresh] * (init.verifier.refine_settings.rounds * len(stepped)), calls


def test_a_pose_confirmed_by_depth_alone_holds_its_object_without_the_filter_or_re_initialization(renderer, objects, perception, monkeypatch):
    """The box's colour fails at every pose (as a product update's does) while its shape passes: its carried pose holds it.

    With ``shape_holds`` (the default) the box keeps its carried pose without a filter step
    on the frames it is not challenged and is never re-initialized; without it the filter
    steps every frame and the box, failing the gate, is re-initialized after ``lost_after`` frames.
    """
    import selfpose.estimation.verifier as verifier
    from selfpose.estimation.tracking import PoseTracker, TrackSettings

    names, camera, frame, init, start = _started_sweep(renderer, perception)
    box_net = perception.autoencoders["cracker_box"]
    evaluate = verifier.evaluate_pose

    def colour_fails_for_the_box(*args, **kwargs):
        v = evaluate(*args, **kwargs)
        if args[8] is box_net and v.accepted:
            return Verdict(False, 0.2, v.depth_error_m, v.points, "similarity 0.20 < 0.5", v.agreement, v.shape)
        return v

    monkeypatch.setattr(verifier, "evaluate_pose", colour_fails_for_the_box)
    runs = {}
    for holds in (True, False):
        tracker = PoseTracker(init, TrackSettings(particles=60, shape_holds=holds, reinit_attempts=1), seed=3)
        tracker.start(start, K, camera(0.0))
        stepped, reinitialized, shape = [], [], []
        for i in range(1, 7):
            rgb, depth, masks, truth = frame(camera(4.0 * i))
            init.detector = _stub(perception, masks, depth)
            out = tracker.update(rgb, depth, K, camera(4.0 * i))
            box = out.poses["cracker_box"]
            stepped.append(box.T_filter is not None)
            reinitialized.append("cracker_box" in out.reinitialized)
            shape.append(box.verdict.shape and not box.accepted)
        runs[holds] = stepped, reinitialized, shape
    stepped, reinitialized, shape = runs[True]
    assert all(shape)  # the shape check passed on every frame, the gate never
    assert not any(reinitialized) and stepped.count(False) >= 4  # held: the filter only when it challenges
    stepped, reinitialized, _ = runs[False]
    assert all(stepped) and any(reinitialized)  # not held: the filter every frame, then lost and initialized again


def test_the_better_candidate_rule_prefers_a_passed_pose_then_the_carried_one_within_the_margin():
    from selfpose.estimation.evaluation import Verdict
    from selfpose.estimation.initialization import ObjectPose
    from selfpose.estimation.tracking import better_candidate

    def pose(accepted, e):  # an accepted pose here passes the shape check too
        return ObjectPose("x", np.eye(4), Verdict(accepted, 0.9, e, 100, "" if accepted else "failed", shape=accepted))

    assert better_candidate(pose(True, 0.004), carried := pose(False, 0.001)) is not carried  # passed beats failed
    assert better_candidate(pose(False, 0.001), carried := pose(True, 0.004)) is carried
    assert better_candidate(pose(True, 0.0035), carried := pose(True, 0.004)) is carried  # within the margin: the carried stays
    assert better_candidate(filtered := pose(True, 0.002), pose(True, 0.004)) is filtered  # clearly better depth: the filter's
    assert better_candidate(filtered := pose(False, 0.002), pose(False, 0.004)) is filtered  # both failed: the filter's counts

    def shaped(e):  # failed on colour, confirmed by depth
        return ObjectPose("x", np.eye(4), Verdict(False, 0.2, e, 100, "similarity 0.20 < 0.5", shape=True))

    assert better_candidate(pose(False, 0.001), carried := shaped(0.004)) is carried  # shape-only beats failed
    assert better_candidate(filtered := pose(True, 0.004), shaped(0.001)) is filtered  # passed beats shape-only
    assert better_candidate(shaped(0.0035), carried := shaped(0.004)) is carried  # same rank: the margin rule
    assert better_candidate(filtered := shaped(0.002), shaped(0.004)) is filtered
    colour_only = ObjectPose("x", np.eye(4), Verdict(True, 0.55, 0.001, 100))  # colour passed, depth over the rendered object did not
    assert better_candidate(colour_only, carried := shaped(0.004)) is carried and better_candidate(colour_only, pose(False, 0.001)) is colour_only


def test_the_shape_check_confirms_a_pose_by_depth_alone_and_rejects_a_shifted_one(renderer, objects):
    """Colour made useless (s* above 1): the true pose fails the gate but passes its shape check; 5 cm off fails both."""
    model, net, _, _, camera = objects["cracker_box"]
    T = TRUE["cracker_box"]
    rgb, depth, (mask,) = _frame(renderer, [(model, T)])
    blind = GateSettings(min_similarity=1.01)

    def verdict(T_est, predicted):
        ren = renderer.render(K, SIZE, [(model, T_est)], CLEAN_LIGHTING)
        return evaluate_pose(rgb, depth, K, predicted, T_est, ren.rgb, ren.depth, ren.mask == 1, net, camera, blind)

    good = verdict(T, mask)
    assert not good.accepted and good.reason.startswith("similarity") and good.shape and good.shape_passed and good.rank == 2
    # the segmentation elsewhere (an object it takes for another): the shape check asks only the depth
    assert verdict(T, np.roll(mask, 80, axis=1)).shape
    shifted = verdict(_pose(T[:3, :3], T[:3, 3] + [0.05, 0, 0]), mask)
    assert not shifted.shape and shifted.rank == 0
    turned = verdict(_pose(T[:3, :3] @ axis_angle(np.array([0, 0, 1.0]), np.pi / 2), T[:3, 3]), mask)
    assert not turned.shape


def test_an_object_colour_cannot_judge_ends_initialization_shape_only_after_its_shape_attempts(renderer, objects, perception):
    """Segmented, but colour made useless: the initializer stops after ``shape_attempts`` with its best pose, shape-only and right."""
    from selfpose.estimation.evaluation import GateSettings

    T_can = _pose(TRUE["tomato_soup_can"][:3, :3], [-0.02, 0.01, 0.5])
    rgb, depth, (m_can,) = _frame(renderer, [(objects["tomato_soup_can"][0], T_can)])
    init = _initializer(perception, renderer, gate=GateSettings(min_similarity=1.01))
    init.detector = _stub(perception, {"tomato_soup_can": m_can}, depth)
    (r,) = init(rgb, depth, K, ["tomato_soup_can"])
    assert not r.accepted and r.verdict.shape, r.verdict.reason
    assert r.attempts == init.settings.shape_attempts < init.settings.max_attempts
    assert add_s(r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], T_can[:3, :3], T_can[:3, 3], perception.models["tomato_soup_can"].vertices) < 0.01


def test_a_pose_initialized_inside_a_tracked_neighbour_is_rejected(renderer, objects, perception):
    """A re-initialization sees the tracked objects: the can's right pose fails when a verified box is said to stand where it is."""
    from selfpose.estimation.initialization import ObjectPose

    T_can = _pose(TRUE["tomato_soup_can"][:3, :3], [-0.02, 0.01, 0.5])
    rgb, depth, (m_can,) = _frame(renderer, [(objects["tomato_soup_can"][0], T_can)])
    init = _initializer(perception, renderer, max_attempts=1)
    init.detector = _stub(perception, {"tomato_soup_can": m_can}, depth)
    (alone,) = init(rgb, depth, K, ["tomato_soup_can"])
    assert alone.accepted, alone.verdict.reason
    # the box lies flat right behind the can (its 7 cm side along the view), its front face 1 cm behind the can's axis:
    # the can stays in view, its back sits up to 2.4 cm deep inside the box
    box = ObjectPose("cracker_box", _pose(rot_y(np.pi / 2), T_can[:3, 3] + [0.0, 0.0, 0.045]), Verdict(True, 0.9, 0.001, 500))
    (inside,) = init(rgb, depth, K, ["tomato_soup_can"], fixed={"cracker_box": box})
    assert not inside.accepted and inside.verdict.reason.startswith("intersects cracker_box"), inside.verdict.reason


def test_an_object_without_a_segmentation_class_is_found_from_a_hint_and_vouched_for_by_depth(renderer, objects, perception):
    """The segmentation knows only the box; the can's pixels come as a hint and colour is made useless (s* above 1)."""
    from dataclasses import replace

    from selfpose.estimation.evaluation import GateSettings

    partial = replace(perception, classes=["cracker_box"])
    assert partial.label("tomato_soup_can") == partial.UNSEGMENTED
    T_can = _pose(TRUE["tomato_soup_can"][:3, :3], [-0.02, 0.01, 0.5])
    rgb, depth, (m_can,) = _frame(renderer, [(objects["tomato_soup_can"][0], T_can)])
    init = _initializer(partial, renderer, gate=GateSettings(min_similarity=1.01))
    init.detector = _stub(partial, {}, depth)  # the network finds nothing
    (r,) = init(rgb, depth, K, ["tomato_soup_can"], hints={"tomato_soup_can": m_can})
    assert r.method == "global"
    assert r.accepted and r.verdict.reason.startswith("vouched"), r.verdict.reason
    assert add_s(r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], T_can[:3, :3], T_can[:3, 3], perception.models["tomato_soup_can"].vertices) < 0.01
    # without the rule, or with pixels that are not the object's, nothing is accepted
    init.settings = replace(init.settings, gate=GateSettings(min_similarity=1.01, depth_vouch=False))
    assert not init(rgb, depth, K, ["tomato_soup_can"], hints={"tomato_soup_can": m_can})[0].accepted
    init.settings = replace(init.settings, gate=GateSettings(min_similarity=1.01))
    elsewhere = np.roll(m_can, 60, axis=1)
    assert not init(rgb, depth, K, ["tomato_soup_can"], hints={"tomato_soup_can": elsewhere})[0].accepted


def _on_table(model, xy, yaw):
    """T_world_obj of ``model`` standing on the table z = 0 (its model z up), at ``xy`` turned by ``yaw``."""
    R = axis_angle(np.array([0.0, 0.0, 1.0]), yaw)
    z = -float((model.vertices @ R.T)[:, 2].min())
    return _pose(R, [xy[0], xy[1], z])


def test_an_object_without_a_segmentation_class_is_found_from_depth_among_segmented_ones(renderer, objects, perception):
    """A table with the box (segmented) and the can (no class, no hint, colour made useless): the can's pixels come from depth alone."""
    from selfpose.data.synthetic import table_model
    from selfpose.estimation.evaluation import GateSettings
    from selfpose.geometry import invert, look_at

    partial = replace(perception, classes=["cracker_box"])
    box, can = objects["cracker_box"][0], objects["tomato_soup_can"][0]
    T_cam_world = invert(look_at(np.array([0.0, -0.32, 0.42]), np.array([0.0, 0.0, 0.04]), up=(0.0, 0.0, 1.0)))
    T_box, T_can = T_cam_world @ _on_table(box, (0.07, 0.02), 0.4), T_cam_world @ _on_table(can, (-0.07, -0.01), 1.1)
    table = table_model("table", np.full((8, 8, 3), 120, np.uint8))
    rgb, depth, (m_box, m_can, _) = _frame(renderer, [(box, T_box), (can, T_can), (table, T_cam_world)])
    init = _initializer(partial, renderer, gate=GateSettings(min_similarity=1.01))
    init.detector = _stub(partial, {"cracker_box": m_box}, depth)
    _, masks = init.segment(rgb, depth, ["cracker_box", "tomato_soup_can"], K=K)  # the table's plane fitted to the depth
    found = masks["tomato_soup_can"][1]
    assert found is not None and (found & m_can).sum() / (found | m_can).sum() > 0.8
    placed = {"cracker_box": ObjectPose("cracker_box", T_box, Verdict(True, 0.9, 0.001, 500))}  # as a tracker's verified object
    (r,) = init(rgb, depth, K, ["tomato_soup_can"], fixed=placed)
    assert r.method == "global" and r.accepted and r.verdict.reason.startswith("vouched"), r.verdict.reason
    assert add_s(r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], T_can[:3, :3], T_can[:3, 3], can.vertices) < 0.01
    (named,) = init(rgb, depth, K, ["tomato_soup_can"], also_present=["cracker_box"])  # the box only named, not estimated
    assert named.accepted and add_s(named.T_cam_obj[:3, :3], named.T_cam_obj[:3, 3], T_can[:3, :3], T_can[:3, 3], can.vertices) < 0.01
    # without depth objects the can has no pixels of its own: its global search covers the whole frame and nothing vouches for it
    init.settings = replace(init.settings, depth_objects=False)
    assert init.segment(rgb, depth, ["cracker_box", "tomato_soup_can"], K=K)[1]["tomato_soup_can"][1] is None


def test_a_pose_that_sinks_into_the_table_fails_and_one_standing_on_it_passes(renderer, objects, perception):
    """The can's right pose, with the table's plane put 3 cm above its lowest point (a pose that would sink 3 cm), then below it."""
    from selfpose.estimation.evaluation import support_depth
    from selfpose.estimation.verifier import PoseVerifier

    T_can = _pose(TRUE["tomato_soup_can"][:3, :3], [-0.02, 0.01, 0.5])
    rgb, depth, (m_can,) = _frame(renderer, [(objects["tomato_soup_can"][0], T_can)])
    verifier = PoseVerifier(perception, renderer)
    up = -T_can[:3, 1]  # any direction serves as the table's normal here
    points = verifier._points("tomato_soup_can")
    lowest = float(((points @ T_can[:3, :3].T + T_can[:3, 3]) @ up).min())
    results = {}
    for name, offset in (("sunk", 0.03), ("standing", -0.002)):
        plane = np.append(up, -(lowest + offset))
        r = results[name] = ObjectPose("tomato_soup_can", T_can.copy(), Verdict.failed("not evaluated"))
        verifier.verify(["tomato_soup_can"], {"tomato_soup_can": r}, rgb, depth, K, {"tomato_soup_can": (None, m_can)}, support=plane)
        assert support_depth(points, r.T_cam_obj, plane) == pytest.approx(max(offset, 0.0), abs=0.004)
    assert not results["sunk"].accepted and results["sunk"].verdict.reason.startswith("sinks") and results["sunk"].verdict.rank == 0
    assert results["standing"].accepted, results["standing"].verdict.reason


def test_the_likelihood_is_the_gaussian_of_the_similarity_floored_at_the_smallest_normal_float():
    """exp(−½ ((1 − s/s_max)/σ)²), exactly as computed without a floor wherever that is a normal float32, e^−87 below."""
    from types import SimpleNamespace

    import torch

    from selfpose.estimation.rbpf import LIKELIHOOD_EXPONENT_FLOOR, FilterSettings, PoseRBPF

    settings = FilterSettings()
    sim = torch.linspace(-1.0, 0.9, 5001).reshape(1, -1)
    top = float(sim.max())
    plain = sim.mul(-1.0 / (top * settings.likelihood_width)).add(1.0 / settings.likelihood_width).square().mul(-0.5).exp()
    lik = PoseRBPF._likelihood(SimpleNamespace(settings=settings), sim.clone())
    normal = plain >= float(np.exp(LIKELIHOOD_EXPONENT_FLOOR))
    assert normal.any() and (~normal).any()  # both sides of the floor are exercised
    assert torch.equal(lik[normal], plain[normal])
    assert torch.all(lik[~normal] == torch.tensor(LIKELIHOOD_EXPONENT_FLOOR).exp())
    assert float(lik.max()) == 1.0


def test_the_filter_encodes_its_rois_in_bfloat16_only_where_the_cpu_has_it_and_leaves_the_network_as_it_was(objects):
    """"fp32" is the network's own encoding; "bf16" (native CPUs only) codes within 0.01 of it, unit length; "auto" picks by CPU."""
    import torch

    from selfpose.estimation.rbpf import FilterSettings, PoseRBPF
    from selfpose.precision import cpu_has_bf16, resolve

    model, net, book, _, camera = objects["cracker_box"]
    rois = np.random.default_rng(3).integers(0, 256, (40, 32, 32, 3), dtype=np.uint8)
    with torch.inference_mode():
        plain = net.encode(roi_tensor(rois))
        fp32 = PoseRBPF(net, book, camera, FilterSettings(encoder_precision="fp32"))._encode(rois)
        assert torch.equal(fp32, plain)
        auto = PoseRBPF(net, book, camera, FilterSettings())
        assert auto._bf16 == (resolve("auto") == "bf16") == cpu_has_bf16()
        if cpu_has_bf16():
            bf16 = PoseRBPF(net, book, camera, FilterSettings(encoder_precision="bf16"))._encode(rois)
            assert bf16.dtype == torch.float32
            assert float((bf16 - plain).abs().max()) < 0.01
            assert torch.allclose(bf16.norm(dim=1), torch.ones(len(rois)), atol=1e-5)
        assert torch.equal(net.encode(roi_tensor(rois)), plain)  # a filter does not change the network the gate encodes with
    with pytest.raises(ValueError, match="precision"):
        PoseRBPF(net, book, camera, FilterSettings(encoder_precision="half"))
