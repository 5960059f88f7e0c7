"""Objects without a segmentation class found from depth: the table's plane fitted, the unexplained blobs given out."""

from __future__ import annotations

import numpy as np
import pytest

from selfpose.estimation.depth_objects import above_plane, fit_plane, unexplained_masks
from selfpose.geometry import backproject, intrinsics

K = intrinsics(300.0, 300.0, 159.5, 119.5)
H, W = 240, 320


def _table_depth(normal, d, noise=0.0005, seed=0):
    """Depth (H, W) of the plane n·p + d = 0 seen from the origin, with a box-shaped bump standing on it and noise."""
    n = np.asarray(normal, dtype=np.float64)
    n /= np.linalg.norm(n)
    rays = backproject(np.ones((H, W), np.float32), K)  # points at z = 1 along each pixel's ray
    z = -d / (rays @ n)
    z = np.where(z > 0, z, 0.0)
    z = z + np.random.default_rng(seed).normal(0, noise, z.shape)
    z[100:140, 60:110] -= 0.05  # something 5 cm nearer than the table there
    return z.astype(np.float32), np.append(n, d)


def test_fit_plane_finds_the_table_under_what_stands_on_it():
    depth, truth = _table_depth([0.0, -0.6, -0.8], 0.5)
    plane = fit_plane(depth, K)
    assert plane is not None
    assert abs(float(plane[:3] @ truth[:3])) > 0.999 and abs(abs(plane[3]) - truth[3]) < 0.003
    assert plane[3] > 0  # oriented towards the camera: what stands on it is "above"
    above = above_plane(depth, K, plane)
    assert above[105:135, 65:105].all() and above.sum() < 40 * 50 * 1.2
    depth[:] = 0
    assert fit_plane(depth, K) is None


def test_a_plane_known_roughly_is_fitted_to_the_table_the_frame_measures():
    """Forward kinematics' table is tilted by the hand-eye error: 0.01 rad leaves a third of the table above a 5 mm clearance; fitted near it, none."""
    from selfpose.rotations import rot_x

    depth, truth = _table_depth([0.0, -0.6, -0.8], 0.5)
    rough = np.append(rot_x(-0.01) @ truth[:3], truth[3])
    assert above_plane(depth, K, rough).sum() > 0.3 * H * W  # the table itself "stands" above the rough plane
    plane = fit_plane(depth, K, near=rough)
    assert abs(float(plane[:3] @ truth[:3])) > 0.9999 and abs(plane[3] - truth[3]) < 0.002
    above = above_plane(depth, K, plane)
    assert above[105:135, 65:105].all() and above.sum() < 40 * 50 * 1.2
    far = np.append(truth[:3], truth[3] + 0.2)  # a plane 20 cm off: no table point near it
    assert fit_plane(depth, K, near=far) is None


def test_unexplained_blobs_go_to_the_largest_objects_and_explained_pixels_are_left_out():
    above = np.zeros((H, W), bool)
    above[20:80, 20:80] = True  # 3,600 px: explained by a segmented object
    above[100:160, 100:150] = True  # 3,000 px
    above[30:50, 200:230] = True  # 600 px
    above[200:205, 10:15] = True  # 25 px: noise
    explained = np.zeros((H, W), bool)
    explained[22:78, 22:78] = True  # the segmentation's mask, slightly smaller than the object
    masks = unexplained_masks(["small", "big", "third"], above, explained, {"small": 0.08, "big": 0.2, "third": 0.05}, min_pixels=40)
    assert set(masks) == {"big", "small"}  # two blobs left: the explained one and the noise are not given out
    assert [len(m) for m in masks.values()] == [1, 1]
    (big,), (small,) = masks["big"], masks["small"]
    assert big[130, 120] and big.sum() > 2800
    assert small[40, 210] and not small[130, 120]
    tries = unexplained_masks(["small"], above, explained, {"small": 0.08}, min_pixels=40, alternatives=3)["small"]
    assert len(tries) == 2 and tries[0][130, 120] and tries[1][40, 210]  # its own blob (the largest), then the other
    depth = np.full((H, W), 0.5)  # at 0.5 m with f = 500 px, a face of 4 x 6 cm is 2,400 px
    few = unexplained_masks(["small"], above, explained, {"small": 0.08}, min_pixels=40, alternatives=3, min_alternative_share=0.25,
                            depth=depth, focal_px=500.0, smallest_face_m2={"small": 0.04 * 0.06})["small"]
    assert len(few) == 2  # the 600-px blob is a quarter of the object's smallest silhouette: still a candidate
    few = unexplained_masks(["small"], above, explained, {"small": 0.08}, min_pixels=40, alternatives=3, min_alternative_share=0.3,
                            depth=depth, focal_px=500.0, smallest_face_m2={"small": 0.04 * 0.06})["small"]
    assert len(few) == 1 and few[0][130, 120]  # below 30% of it: a sliver, no attempt; its own blob stays whatever its size
    assert unexplained_masks([], above, explained, {}) == {}


@pytest.mark.trains_networks
def test_a_holed_untextured_scan_is_estimated_in_the_world_from_depth_alone(tmp_path, renderer):
    """A non-watertight mesh with no texture, imported, its auto-encoder briefly trained; the segmentation knows another object only.

    The world puts it on the table; the standard view's frame; the initializer finds it from depth (the table's plane fitted,
    nothing segmented explains it), searches its pose globally over its codebook, and the gate's depth vouch accepts it.
    """
    import trimesh

    from selfpose.collect.waypoints import default_view
    from selfpose.estimation.initialization import InitSettings, PoseInitializer
    from selfpose.estimation.rbpf import FilterSettings
    from selfpose.evaluate.pose_error import add_s
    from selfpose.objects.catalog import Catalog
    from selfpose.objects.importer import import_model
    from selfpose.perception.autoencoder import AutoencoderConfig
    from selfpose.perception.codebook import build_codebook
    from selfpose.perception.models import PerceptionModels, load_autoencoder
    from selfpose.perception.rotation_grid import RotationGrid
    from selfpose.perception.segmentation import SegmentationNet, SegmentationNetConfig
    from selfpose.train.autoencoder import train_autoencoder
    from selfpose.train.profiles import AutoencoderTraining
    from selfpose.world.config import WorldConfig, noiseless
    from selfpose.world.factory import make_world

    box = trimesh.creation.box(extents=(0.09, 0.05, 0.13)).subdivide().subdivide()
    rng = np.random.default_rng(3)
    bottom = box.triangles_center[:, 2] < -0.064
    keep = ~bottom & (rng.random(len(box.faces)) > 0.04)  # a scan: no bottom, a few holes
    scan = trimesh.Trimesh(box.vertices, box.faces[keep], process=False)
    scan.export(tmp_path / "scan.ply")
    result = import_model(tmp_path / "scan.ply", name="holed_scan", untextured=True)
    assert any("not watertight" in w for w in result.warnings)
    cache = tmp_path / "cache"
    catalog = Catalog(cache)
    catalog.add(result.model)
    model = catalog.get("holed_scan")

    cfg = AutoencoderTraining(steps=400, batch_size=16, lr=3e-3, net=AutoencoderConfig(roi_size=32, code_dim=64, width=16), render_depth=0.5,
                              checkpoint_every=1000, precision="fp32")
    net, _ = load_autoencoder(train_autoencoder(model, cfg, out_dir=tmp_path / "ae", progress=False, renderer=renderer))
    book = build_codebook(model, net, RotationGrid(15.0), 0.5, renderer=renderer)
    other = SegmentationNet(SegmentationNetConfig(num_classes=1, width=4, stages=2, use_depth=True))  # it segments the brick only
    perception = PerceptionModels(classes=["foam_brick"], models={"holed_scan": model}, segmentation=other, autoencoders={"holed_scan": net},
                                  codebooks={"holed_scan": book}, image_size=(160, 120), render_depth=0.5)
    assert perception.unsegmented == ["holed_scan"]
    with make_world(noiseless(WorldConfig(seed=5)).with_resolution(320, 240), catalog, cache) as w:
        w.workspace.present(names=["holed_scan"], seed=5)
        view = default_view(w.workspace.centre)
        w.robot.move_camera_look_at(view.eye, view.target, view.up)
        frame = w.camera.capture()
        truth = w.oracle.truth(frame)
        T_true = truth.T_cam_obj[next(i for i, n in truth.names.items() if n == "holed_scan")]
    settings = InitSettings(filter=FilterSettings(particles=150, steps=3, seed=1))
    with PoseInitializer(perception, settings, renderer=renderer, cache_dir=cache) as init:
        (r,) = init(frame.rgb, frame.depth, frame.K, ["holed_scan"])
    error = add_s(r.T_cam_obj[:3, :3], r.T_cam_obj[:3, 3], T_true[:3, :3], T_true[:3, 3], model.vertices)
    assert r.method == "global" and r.accepted, r.verdict.reason
    assert error < 0.02, f"ADD-S {error * 1000:.1f} mm"
