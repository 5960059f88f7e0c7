"""Scene fusion on rendered views of a static scene: consensus, the joint refinement, labels only where the fused pose explains the depth."""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.estimation.fusion import FusionSettings, SceneFusion, SceneView, consensus, shape_distance, silhouette_iou, view_spread_deg
from selfpose.estimation.sdf import cached_sdf
from selfpose.evaluate.pose_error import add, add_s
from selfpose.geometry import intrinsics, invert, look_at, make_transform
from selfpose.objects.catalog import Catalog
from selfpose.rotations import rot_x, rot_z, rotvec_to_matrix

K = intrinsics(320.0, 320.0, 159.5, 119.5)
SIZE = (320, 240)
NAMES = ("cracker_box", "tomato_soup_can")
TRUTH = {
    "cracker_box": make_transform(rot_z(0.4), [0.05, -0.02, 0.107]),
    "tomato_soup_can": make_transform(rot_z(1.1), [-0.06, 0.05, 0.051]),
}


@pytest.fixture(scope="module")
def scene(renderer):
    """Models, SDFs and 12 views over 110° of azimuth: depth rendered at the true cameras, FK poses with 5 mm / 0.01 rad noise."""
    catalog = Catalog()
    models = {n: catalog.get(n) for n in NAMES}
    sdfs = {n: cached_sdf(models[n]) for n in NAMES}
    rng = np.random.default_rng(7)
    views, true_cams = [], []
    for az in np.radians(np.linspace(0.0, 110.0, 12)):
        eye = 0.6 * np.array([np.cos(az) * np.cos(0.7), np.sin(az) * np.cos(0.7), np.sin(0.7)])
        T_true = look_at(eye, np.array([0.0, 0.0, 0.06]), np.array([0.0, 0.0, 1.0]))
        out = renderer.render(K, SIZE, [(models[n], invert(T_true) @ TRUTH[n]) for n in NAMES])
        noise = make_transform(rotvec_to_matrix(rng.normal(0.0, 0.01 / np.sqrt(3), 3)), rng.normal(0.0, 0.005 / np.sqrt(3), 3))
        views.append(SceneView(out.depth, K, T_true @ noise))
        true_cams.append(T_true)
    return models, sdfs, views, true_cams


def _candidates(views, true_cams, rng, outliers: dict[str, list[int]]):
    """Each view's single-frame estimates: the truth in its true camera (1 mm noise, the can spun about its axis), or an outlier."""
    for i, (view, T_true) in enumerate(zip(views, true_cams)):
        view.candidates = {}
        for n in NAMES:
            T = invert(T_true) @ TRUTH[n]
            if n == "tomato_soup_can":
                T = T @ make_transform(rot_z(rng.uniform(0, 2 * np.pi)), np.zeros(3))  # a spin the shape does not show
            T[:3, 3] += rng.normal(0.0, 0.001, 3)
            if i in outliers.get(n, []):
                T = T @ make_transform(rot_x(np.pi), [0.0, 0.0, 0.0]) if i % 2 else T @ make_transform(np.eye(3), [0.05, 0.0, 0.0])
            view.candidates[n] = T


def test_the_shape_distance_ignores_a_spin_about_a_can_s_axis_but_not_a_shift():
    model = Catalog().get("tomato_soup_can")
    points = np.asarray(model.vertices, dtype=np.float64)
    T = TRUTH["tomato_soup_can"]
    assert shape_distance(points, T, T @ make_transform(rot_z(1.3), np.zeros(3))) < 0.002
    assert shape_distance(points, T, T @ make_transform(np.eye(3), [0.03, 0.0, 0.0])) > 0.015


def test_fusion_recovers_the_poses_within_3_mm_though_30_percent_of_the_views_are_wrong(renderer, scene):
    """Per object 3–4 of 12 candidates are wrong: 5 cm off (no inliers) or flipped by 180° (the box's shape hides it; its orientation is outvoted)."""
    models, sdfs, views, true_cams = scene
    wrong = {"cracker_box": [1, 4, 8, 11], "tomato_soup_can": [2, 5, 7]}  # flipped (odd), 5 cm off (even)
    _candidates(views, true_cams, np.random.default_rng(3), wrong)
    fusion = SceneFusion(models, sdfs, renderer)
    result = fusion(views, NAMES)
    for n in NAMES:
        o = result.objects[n]
        assert o.fused, o.reason
        assert sorted(set(range(12)) - set(o.inliers)) == [i for i in wrong[n] if i % 2 == 0]
        T, G = o.T_base_obj, TRUTH[n]
        assert add_s(T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3], models[n].vertices) < 0.003
        assert len(o.explained) >= 10  # labels reach the views whose single-frame estimate was wrong
    box = result.objects["cracker_box"].T_base_obj
    assert add(box[:3, :3], box[:3, 3], TRUTH["cracker_box"][:3, :3], TRUTH["cracker_box"][:3, 3], models["cracker_box"].vertices) < 0.003
    # the corrected cameras moved toward the true ones
    before = np.median([np.linalg.norm(v.T_base_cam[:3, 3] - T[:3, 3]) for v, T in zip(views, true_cams)])
    after = np.median([np.linalg.norm(C[:3, 3] - T[:3, 3]) for C, T in zip(result.T_base_cams, true_cams)])
    assert after < before
    assert [n for n, _ in result.labels(1)] == list(NAMES)


def test_views_that_disagree_with_no_majority_give_no_label(renderer, scene):
    """Six views: the box right in three, the same 5 cm off in the other three (three against three); the can right in the five that have it."""
    models, sdfs, views, true_cams = scene
    few = views[:6]
    _candidates(few, true_cams[:6], np.random.default_rng(4), {})
    for v in few[3:]:
        v.candidates["cracker_box"] = invert(v.T_base_cam) @ TRUTH["cracker_box"] @ make_transform(np.eye(3), [0.05, 0.0, 0.0])
    few[1].candidates.pop("tomato_soup_can")
    result = SceneFusion(models, sdfs, renderer, FusionSettings(min_spread_deg=0.0))(few, NAMES)
    box = result.objects["cracker_box"]
    assert not box.fused and box.reason.startswith("no majority"), box.reason
    assert all("cracker_box" not in [n for n, _ in result.labels(v)] for v in range(6))
    assert result.objects["tomato_soup_can"].fused, result.objects["tomato_soup_can"].reason


def test_consensus_and_view_spread_on_plain_poses():
    points = np.array([[0.05, 0, 0], [0, 0.05, 0], [0, 0, 0.05], [-0.05, 0, 0]])
    good = [make_transform(np.eye(3), [0.001 * i, 0, 0]) for i in range(4)]
    bad = [make_transform(np.eye(3), [0.1, 0, 0]), make_transform(rot_x(np.pi / 2), [0, 0, 0])]
    best, inliers = consensus(np.array(bad[:1] + good + bad[1:]), points, 0.01)
    assert inliers == [1, 2, 3, 4] and best in inliers
    cams = [make_transform(np.eye(3), [np.cos(a), np.sin(a), 0.0]) for a in np.radians([0.0, 30.0, 90.0])]
    assert view_spread_deg(np.eye(4), cams) == pytest.approx(90.0)


def _shape_only_views(renderer, scene, rng, dilate_px: int = 0):
    """The views with the box's colour candidates gone (its look differs from its model) and its poses in ``shape_candidates``.

    3 of 12 are 5 cm off. ``foreground`` is what stands on the table: both objects' pixels at the
    true camera (dilated by ``dilate_px``: more stands there than the box's pose shows).
    """
    import cv2

    models, sdfs, views, true_cams = scene
    _candidates(views, true_cams, rng, {"cracker_box": [0, 4, 8]})
    for v, T_true in zip(views, true_cams):
        v.shape_candidates = {"cracker_box": v.candidates.pop("cracker_box")}
        fg = renderer.render(K, SIZE, [(models[n], invert(T_true) @ TRUTH[n]) for n in NAMES]).mask > 0
        if dilate_px:
            fg = cv2.dilate(fg.astype(np.uint8), np.ones((2 * dilate_px + 1,) * 2, np.uint8)).astype(bool)
        v.foreground = fg
    return models, sdfs, views


def test_an_object_no_view_verified_is_fused_from_its_shape_only_candidates_where_depth_and_silhouette_agree(renderer, scene):
    models, sdfs, views = _shape_only_views(renderer, scene, np.random.default_rng(5))
    for v in views:  # a wrong shape-only pose of the can: ignored, the can's colour candidates vote
        v.shape_candidates["tomato_soup_can"] = v.candidates["tomato_soup_can"] @ make_transform(np.eye(3), [0.04, 0.0, 0.0])
    for i, shift in ((1, [0.05, 0.0, 0.0]), (2, [0.0, 0.05, 0.0])):  # colour passed two wrong poses by chance (s near its threshold)
        views[i].candidates["cracker_box"] = views[i].shape_candidates["cracker_box"] @ make_transform(np.eye(3), shift)
    result = SceneFusion(models, sdfs, renderer)(views, NAMES)
    box, can = result.objects["cracker_box"], result.objects["tomato_soup_can"]
    assert box.fused and box.shape_only, box.reason
    assert sorted(set(range(12)) - set(box.inliers)) == [0, 4, 8]
    T, G = box.T_base_obj, TRUTH["cracker_box"]
    assert add_s(T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3], models["cracker_box"].vertices) < 0.003
    assert len(box.explained) >= 10
    assert can.fused and not can.shape_only
    T, G = can.T_base_obj, TRUTH["tomato_soup_can"]
    assert add_s(T[:3, :3], T[:3, 3], G[:3, :3], G[:3, 3], models["tomato_soup_can"].vertices) < 0.003


def test_a_shape_only_object_whose_silhouette_does_not_cover_what_stands_there_gets_no_label(renderer, scene):
    models, sdfs, views = _shape_only_views(renderer, scene, np.random.default_rng(6), dilate_px=25)
    result = SceneFusion(models, sdfs, renderer)(views, NAMES)
    box = result.objects["cracker_box"]
    assert not box.fused and "silhouette" in box.reason, box.reason
    assert all("cracker_box" not in [n for n, _ in result.labels(v)] for v in range(12))
    for v in views:  # without knowing what stands on the table, shape alone labels nothing either
        v.foreground = None
    assert not SceneFusion(models, sdfs, renderer)(views, NAMES).objects["cracker_box"].fused


def test_a_fused_pose_that_leaves_what_stands_there_uncovered_gets_no_label(renderer, scene):
    """Every view agrees on the box and its depth fits, but more stands there than the box's pose shows (its
    silhouette dilated by 10 px in the foreground): the box is refused; with the foreground it has, it is labelled."""
    import cv2

    models, sdfs, views, true_cams = scene
    _candidates(views, true_cams, np.random.default_rng(8), {})
    exact = []
    for v, T_true in zip(views, true_cams):
        box = renderer.render(K, SIZE, [(models["cracker_box"], invert(T_true) @ TRUTH["cracker_box"])]).mask > 0
        exact.append(box)
        v.foreground = cv2.dilate(box.astype(np.uint8), np.ones((21, 21), np.uint8)).astype(bool)
    box = SceneFusion(models, sdfs, renderer)(views, ["cracker_box"]).objects["cracker_box"]
    assert not box.fused and "uncovered" in box.reason, box.reason
    assert len(box.explained) >= 10  # its depth alone explained the views
    for v, fg in zip(views, exact):
        v.foreground = fg
    box = SceneFusion(models, sdfs, renderer)(views, ["cracker_box"]).objects["cracker_box"]
    assert box.fused, box.reason
    assert np.median(box.coverage) > 0.9


def test_silhouette_iou_counts_the_foreground_blobs_the_silhouette_touches():
    fg = np.zeros((20, 40), bool)
    fg[5:15, 2:12] = True  # the object's blob, 100 px
    fg[5:15, 25:35] = True  # another, apart
    sil = np.zeros_like(fg)
    sil[5:15, 2:7] = True  # covers half of the first
    assert silhouette_iou(sil, fg) == pytest.approx(0.5)
    assert silhouette_iou(fg & (np.arange(40) < 20), fg) == pytest.approx(1.0)
    assert silhouette_iou(np.zeros_like(fg), fg) == 0.0


def test_silhouettes_are_cut_as_the_foreground_is_before_they_are_compared(renderer, scene):
    """The foreground holds what stands 1 cm above the table or more; the rendered silhouettes lose their lowest centimetre the same way."""
    from selfpose.geometry import backproject

    models, sdfs, views, true_cams = scene
    _candidates(views, true_cams, np.random.default_rng(9), {})
    for v, T_true in zip(views, true_cams):
        out = renderer.render(K, SIZE, [(models[n], invert(T_true) @ TRUTH[n]) for n in NAMES])
        height = (backproject(out.depth, K) @ T_true[:3, :3].T + T_true[:3, 3])[..., 2]
        v.foreground = (out.mask > 0) & (height > 0.01)
    uncut = SceneFusion(models, sdfs, renderer, table_z_m=0.0)(views, NAMES).objects
    cut = SceneFusion(models, sdfs, renderer, table_z_m=0.0, foreground_height_m=0.01)(views, NAMES).objects
    for n in NAMES:
        assert cut[n].fused, cut[n].reason
        assert np.median(cut[n].coverage) > np.median(uncut[n].coverage) + 0.01, (n, np.median(cut[n].coverage), np.median(uncut[n].coverage))
        assert np.median(cut[n].coverage) > 0.95


BOX_POSE = make_transform(rot_z(0.5), [0.02, 0.01, 0.055])  # the pudding box standing on its 35 × 89 mm end


@pytest.fixture(scope="module")
def box_scene(renderer):
    """The pudding box alone in 12 views over 110° of azimuth: depth and what stands there at the true cameras."""
    model = Catalog().get("pudding_box")
    views, true_cams = [], []
    for az in np.radians(np.linspace(0.0, 110.0, 12)):
        eye = 0.6 * np.array([np.cos(az) * np.cos(0.7), np.sin(az) * np.cos(0.7), np.sin(0.7)])
        T_true = look_at(eye, np.array([0.0, 0.0, 0.05]), np.array([0.0, 0.0, 1.0]))
        out = renderer.render(K, SIZE, [(model, invert(T_true) @ BOX_POSE)])
        views.append(SceneView(out.depth, K, T_true, foreground=out.mask > 0))
        true_cams.append(T_true)
    return {"pudding_box": model}, {"pudding_box": cached_sdf(model)}, views


def _box_labels(box_scene, renderer, turn: np.ndarray, **settings):
    """Fuse the box from candidates (gate and shape check passed) that are its true pose turned by ``turn`` (3, 3) about its centre."""
    models, sdfs, views = box_scene
    for v in views:
        v.candidates = {"pudding_box": invert(v.T_base_cam) @ BOX_POSE @ make_transform(turn, np.zeros(3))}
        v.shape_candidates = dict(v.candidates)
    return SceneFusion(models, sdfs, renderer, FusionSettings(**settings))(views, ["pudding_box"]).objects["pudding_box"]


def _box_error(o, model) -> float:
    T = o.T_base_obj
    return add_s(T[:3, :3], T[:3, 3], BOX_POSE[:3, :3], BOX_POSE[:3, 3], model.vertices)


def test_a_box_every_view_passed_turned_90_degrees_is_labelled_at_its_pose_once_fusion_tries_the_turns(box_scene, renderer):
    """Every candidate has the box's 89 and 110 mm sides swapped (turned 90° about its 35 mm axis); the refinement fits each face
    to the depth: without the turns no label is right; with them the turned pose covers what stands there and replaces the voted one."""
    model = box_scene[0]["pudding_box"]
    voted = _box_labels(box_scene, renderer, rot_x(np.pi / 2), turns=False)
    assert not voted.fused or _box_error(voted, model) > 0.005, (voted.reason, _box_error(voted, model))
    box = _box_labels(box_scene, renderer, rot_x(np.pi / 2))
    assert box.fused, box.reason
    assert box.turned.endswith("about x"), box.turned
    assert _box_error(box, model) < 0.003
    assert len(box.explained) >= 10 and box.median_coverage > max(voted.median_coverage, 0.9)


def test_a_box_fused_at_its_pose_is_not_turned(box_scene, renderer):
    model = box_scene[0]["pudding_box"]
    for gain in (FusionSettings().turn_min_gain, 0.0):  # with no margin every turn is tried, and each covers less
        box = _box_labels(box_scene, renderer, np.eye(3), turn_min_gain=gain)
        assert box.fused and box.turned == "", (box.reason, box.turned)
        assert _box_error(box, model) < 0.003
