"""The RoI camera (one definition for training views, codebooks and the filter) and pose from a RoI code."""

import numpy as np
import pytest

from selfpose.geometry import intrinsics, make_transform, project
from selfpose.objects.catalog import Catalog
from selfpose.perception.roi import CLEAN_LIGHTING, RoiCamera, camera_rotation, pose_from_roi, ray_distance, ray_rotation, roi_rotation
from selfpose.perception.rotation_grid import RotationGrid
from selfpose.rotations import random_rotations, rotation_angle

K = intrinsics(500.0, 500.0, 319.5, 239.5)


def test_pose_from_roi_inverts_roi_rotation_anywhere_in_the_image():
    rng = np.random.default_rng(0)
    for R in random_rotations(rng, 20):
        t = np.array([rng.uniform(-0.2, 0.2), rng.uniform(-0.15, 0.15), rng.uniform(0.4, 0.9)])
        u, v = project(K, t[None])[0]
        R_roi = roi_rotation(K, u, v, R)
        T = pose_from_roi(K, u, v, t[2], R_roi)
        np.testing.assert_allclose(T[:3, :3], R, atol=1e-12)
        np.testing.assert_allclose(T[:3, 3], t, atol=1e-12)
        np.testing.assert_allclose(camera_rotation(K, u, v, R_roi), R, atol=1e-12)
        assert ray_distance(K, u, v, t[2]) == pytest.approx(np.linalg.norm(t))


def test_the_ray_rotation_takes_the_optical_axis_to_the_pixel_ray():
    R = ray_rotation(K, 600.0, 20.0)
    d = np.linalg.solve(K, [600.0, 20.0, 1.0])
    np.testing.assert_allclose(R @ [0, 0, 1.0], d / np.linalg.norm(d), atol=1e-12)
    np.testing.assert_allclose(ray_rotation(K, 319.5, 239.5), np.eye(3), atol=1e-12)


def test_a_roi_cut_off_axis_shows_what_the_codebook_renders_on_axis():
    """Crop the RoI of an object rendered near the image corner: it matches the on-axis rendering of its RoI rotation."""
    from selfpose.render.renderer import Renderer

    model = Catalog().get("cracker_box")
    camera = RoiCamera.for_object(model.diameter, 64, 0.6)
    grid = RotationGrid(30.0)
    R_roi = grid.rotations(np.array([40]))[0]
    t = np.array([0.16, -0.1, 0.55])  # about 30° off the optical axis
    u, v = project(K, t[None])[0]
    R = camera_rotation(K, u, v, R_roi)
    with Renderer() as renderer:
        frame = renderer.render(K, (640, 480), [(model, make_transform(R, t))], CLEAN_LIGHTING)
        view = renderer.render_batch(model, camera.K, camera.size, camera.on_axis(R_roi[None]), CLEAN_LIGHTING)
    roi_mask = camera.crop(frame.mask, K, u, v, t[2], nearest=True) > 0
    want = view.mask[0] > 0
    iou = (roi_mask & want).sum() / (roi_mask | want).sum()
    assert iou > 0.93
    roi = camera.crop(frame.rgb, K, u, v, t[2]).astype(float)
    both = roi_mask & want
    assert np.abs(roi[both] - view.rgb[0][both].astype(float)).mean() < 12.0  # grey levels: resampling and shading angle
    # the estimate from the on-axis grid rotation is the true pose
    assert float(rotation_angle(pose_from_roi(K, u, v, t[2], R_roi)[:3, :3], R)) < 1e-9


def test_crops_at_one_centre_are_the_crops_one_by_one():
    """RoiCamera.crops shares one homography among several images and masks: the RoIs of crop, pixel for pixel."""
    rng = np.random.default_rng(1)
    camera = RoiCamera.for_object(0.15, 64, 0.6)
    rgb = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    other = rng.integers(0, 255, (480, 640, 3), dtype=np.uint8)
    mask = np.zeros((480, 640), bool)
    mask[150:330, 200:420] = rng.random((180, 220)) > 0.3
    u, v, z = 301.7, 244.2, 0.58
    a, b, c = camera.crops(K, u, v, z, (rgb, mask), (other, None), (other, mask[::-1]))
    np.testing.assert_array_equal(a, camera.crop(rgb, K, u, v, z, mask=mask))
    np.testing.assert_array_equal(b, camera.crop(other, K, u, v, z))
    np.testing.assert_array_equal(c, camera.crop(other, K, u, v, z, mask=mask[::-1]))
    assert (a == 0).any() and (a > 0).any()
    with pytest.raises(ValueError):
        camera.crops(K, u, v, z, (rgb, mask[:100]))
