"""The system's renderer against analytic geometry: depth, projection, masks, batching, caching."""

from __future__ import annotations

import numpy as np
import pytest
import trimesh

from selfpose.geometry import intrinsics, make_transform
from selfpose.objects.model import Material, ObjectModel
from selfpose.render import Light, Lighting, Renderer, RendererUnavailable, render_object_view
from selfpose.render import context as render_context
from selfpose.rotations import axis_angle

# Face-on boxes present their -z face to the camera; the texture shows upright there.
RED, GREEN, BLUE = (230, 20, 20), (20, 200, 40), (30, 40, 220)


def box_model(
    extents=(0.1, 0.08, 0.06),
    texture: np.ndarray | None = None,
    color=(200, 100, 50),
    physical: Material | None = None,
    name: str = "box",
    specular: float = 0.0,
    shininess: float = 16.0,
) -> ObjectModel:
    """A box with flat normals (one vertex per face corner) and per-face planar UVs.

    UVs put texture row 0 (v = 1) at the top of each face as seen from outside
    with −y as up, so a face-on box shows its texture upright.
    """
    mesh = trimesh.creation.box(extents=extents)
    vertices = mesh.vertices[mesh.faces].reshape(-1, 3)
    faces = np.arange(len(vertices)).reshape(-1, 3)
    normals = np.repeat(mesh.face_normals, 3, axis=0)
    ext = np.asarray(extents, dtype=np.float64)
    uv = np.stack([vertices[:, 0] / ext[0] + 0.5, 0.5 - vertices[:, 1] / ext[1]], axis=1)
    look = {"specular": specular, "shininess": shininess}
    if texture is not None:
        catalog = Material(texture=texture, **look)
    else:
        catalog = Material(vertex_colors=np.tile(np.asarray(color, np.uint8), (len(vertices), 1)), **look)
    return ObjectModel(name, vertices, faces, normals, uv, catalog, physical or catalog, size=ext)


def sphere_model(radius=0.03, subdivisions=4) -> ObjectModel:
    mesh = trimesh.creation.icosphere(subdivisions=subdivisions, radius=radius)
    colors = np.tile(np.array([180, 180, 180], np.uint8), (len(mesh.vertices), 1))
    mat = Material(vertex_colors=colors)
    return ObjectModel("sphere", mesh.vertices, mesh.faces, mesh.vertex_normals, None, mat, mat)


def two_tone_texture() -> np.ndarray:
    """Top half red, bottom half green (image rows; row 0 is the top)."""
    tex = np.zeros((32, 32, 3), np.uint8)
    tex[:16] = RED
    tex[16:] = GREEN
    return tex


def ray_box_depth(K, size, T_cam_obj, extents) -> np.ndarray:
    """Analytic depth (H, W): camera z where each pixel centre's ray first enters the box, 0 on a miss."""
    w, h = size
    u, v = np.meshgrid(np.arange(w, dtype=np.float64), np.arange(h, dtype=np.float64))
    rays = np.stack([u, v, np.ones_like(u)], axis=-1) @ np.linalg.inv(K).T  # z component 1
    R, t = T_cam_obj[:3, :3], T_cam_obj[:3, 3]
    origin = R.T @ -t
    direction = rays @ R  # R^T d for every ray
    half = np.asarray(extents) / 2.0
    with np.errstate(divide="ignore", invalid="ignore"):
        t1 = (-half - origin) / direction
        t2 = (half - origin) / direction
    t_near = np.minimum(t1, t2).max(axis=-1)
    t_far = np.maximum(t1, t2).min(axis=-1)
    hit = (t_near <= t_far) & (t_near > 0)
    return np.where(hit, t_near, 0.0)  # rays have z = 1, so the ray parameter is the depth


def test_depth_of_face_on_box_is_exact(renderer):
    K = intrinsics(300.0, 280.0, 40.3, 33.7)
    size = (80, 64)
    extents = (0.1, 0.08, 0.06)
    T = make_transform(np.eye(3), [0.01, -0.005, 0.4])
    out = renderer.render(K, size, [(box_model(extents), T)])
    expected = ray_box_depth(K, size, T, extents)
    covered = out.mask > 0
    assert out.depth.dtype == np.float32 and out.depth.shape == (64, 80)
    assert covered.sum() > 500
    assert np.abs(out.depth[covered] - 0.37).max() < 1e-5
    assert np.all(out.depth[~covered] == 0)
    # coverage is the analytic one: exactly the pixels whose centres see the front face
    assert np.array_equal(covered, expected > 0)


def test_depth_of_tilted_box_matches_ray_casting(renderer):
    K = intrinsics(320.0, 300.0, 47.2, 38.9)
    size = (96, 80)
    extents = (0.1, 0.08, 0.06)
    T = make_transform(axis_angle([1.0, 0.5, 0.2], 0.6), [-0.01, 0.02, 0.45])
    out = renderer.render(K, size, [(box_model(extents), T)])
    expected = ray_box_depth(K, size, T, extents)
    both = (out.mask > 0) & (expected > 0)
    assert both.sum() > 1500
    err = np.abs(out.depth[both] - expected[both])
    assert err.max() < 1e-3
    assert np.median(err) < 1e-5
    # silhouettes agree up to pixels whose centres lie on the edge
    assert np.sum((out.mask > 0) != (expected > 0)) <= 4


@pytest.mark.parametrize("t", [(0.0, 0.0, 0.4), (0.02, -0.015, 0.4), (-0.03, 0.02, 0.5)])
def test_face_on_plate_projects_to_K_t(renderer, t):
    """A thin fronto-parallel plate maps to a rectangle centred exactly at K·t."""
    K = intrinsics(410.0, 370.0, 52.7, 41.2)  # principal point off-centre, fx ≠ fy
    size = (110, 90)
    extents = (0.03, 0.024, 0.001)
    T = make_transform(np.eye(3), t)
    out = renderer.render(K, size, [(box_model(extents), T)])
    v, u = np.nonzero(out.mask)
    projected = (K @ np.asarray(t))[:2] / t[2]
    assert abs(u.mean() - projected[0]) < 0.5
    assert abs(v.mean() - projected[1]) < 0.5
    assert np.array_equal(out.mask > 0, ray_box_depth(K, size, T, extents) > 0)


def test_sphere_on_axis_is_centred_on_principal_point(renderer):
    K = intrinsics(400.0, 340.0, 45.3, 37.8)
    out = renderer.render(K, (96, 80), [(sphere_model(0.03), make_transform(np.eye(3), [0, 0, 0.4]))])
    v, u = np.nonzero(out.mask)
    assert abs(u.mean() - 45.3) < 0.5 and abs(v.mean() - 37.8) < 0.5
    # radii follow fx and fy: the silhouette is an ellipse with semi-axes f·r/sqrt(z² − r²)
    r, z = 0.03, 0.4
    assert abs((u.max() - u.min() + 1) / 2 - 400.0 * r / np.sqrt(z * z - r * r)) < 1.0
    assert abs((v.max() - v.min() + 1) / 2 - 340.0 * r / np.sqrt(z * z - r * r)) < 1.0


def test_instance_mask_follows_depth_not_draw_order(renderer):
    K = intrinsics(200.0, 200.0, 39.5, 29.5)
    size = (80, 60)
    far = (box_model((0.1, 0.1, 0.02), color=GREEN), make_transform(np.eye(3), [0.03, 0.0, 0.5]))
    near = (box_model((0.06, 0.06, 0.02), color=RED), make_transform(np.eye(3), [-0.02, 0.0, 0.4]))
    out = renderer.render(K, size, [far, near])  # the far one is drawn first
    assert set(np.unique(out.mask)) == {0, 1, 2}
    overlap = (30, 40)  # (v, u): both boxes cover it; the near one (id 2) must win
    assert out.mask[overlap] == 2 and abs(out.depth[overlap] - 0.39) < 1e-5
    only_far = (30, 70)
    assert out.mask[only_far] == 1 and abs(out.depth[only_far] - 0.49) < 1e-5
    assert out.mask[2, 2] == 0 and out.depth[2, 2] == 0


def test_depth_and_mask_alone_are_the_pixels_of_a_full_render(renderer):
    """colour=False draws no colour, and the depth and mask of a colour render, pixel for pixel (textured, vertex-coloured, open meshes, occlusion)."""
    K = intrinsics(200.0, 200.0, 39.5, 29.5)
    size = (80, 60)
    R = axis_angle([0.3, 1.0, 0.2], 0.7)
    vertices = np.array([[-0.05, -0.05, 0], [0.05, -0.05, 0], [0.05, 0.05, 0], [-0.05, 0.05, 0]], np.float32)
    mat = Material(vertex_colors=np.full((4, 3), 150, np.uint8))
    quad = ObjectModel("quad", vertices, np.array([[0, 1, 2], [0, 2, 3]]), np.tile([0.0, 0.0, 1.0], (4, 1)), None, mat, mat)
    scene = [
        (box_model((0.1, 0.1, 0.02), texture=two_tone_texture()), make_transform(R, [0.03, 0.0, 0.5])),
        (box_model((0.06, 0.06, 0.02), color=RED), make_transform(R.T, [-0.02, 0.01, 0.42])),
        (quad, make_transform(R, [-0.04, -0.02, 0.6])),
    ]
    full = renderer.render(K, size, scene)
    alone = renderer.render(K, size, scene, colour=False)
    assert alone.rgb is None
    assert set(np.unique(full.mask)) == {0, 1, 2, 3}
    np.testing.assert_array_equal(alone.depth, full.depth)
    np.testing.assert_array_equal(alone.mask, full.mask)
    again = renderer.render(K, size, scene[:1], colour=False)  # the reused framebuffer cleared of the others
    np.testing.assert_array_equal(again.mask, renderer.render(K, size, scene[:1]).mask)


def test_batch_equals_single_renders(renderer):
    model = box_model(texture=two_tone_texture())
    rng = np.random.default_rng(3)
    n = 5
    poses = np.stack(
        [make_transform(axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)), [0.0, 0.0, 0.35]) for _ in range(n)]
    )
    poses[4, :3, 3] = [0.04, -0.03, 0.3]  # partly outside its RoI: clipped at the tile border
    K = np.stack([intrinsics(150.0 + 10 * i, 140.0 + 5 * i, 23.5 + i, 19.5 - i) for i in range(n)])
    roi = (48, 40)
    small = Renderer(max_views_per_draw=2)  # 3 draws, the last one half full
    try:
        batch = small.render_batch(model, K, roi, poses)
    finally:
        small.release()
    assert batch.rgb.shape == (n, 40, 48, 3) and batch.depth.shape == (n, 40, 48) and batch.mask.shape == (n, 40, 48)
    whole = renderer.render_batch(model, K, roi, poses)
    for i in range(n):
        single = renderer.render(K[i], roi, [(model, poses[i])])
        for b in (batch, whole):
            assert np.abs(b.rgb[i].astype(int) - single.rgb.astype(int)).max() <= 2
            assert np.abs(b.depth[i] - single.depth).max() <= 1e-4
            assert np.array_equal(b.mask[i], single.mask)
    # the clipped view touches its RoI's border, and its neighbour stays clean
    assert batch.mask[4][:, -1].any() or batch.mask[4][0].any()


def test_a_second_lighting_in_the_same_pass_gives_the_images_of_a_second_render(renderer):
    model = box_model(texture=two_tone_texture(), specular=0.5)
    rng = np.random.default_rng(4)
    poses = np.stack([make_transform(axis_angle(rng.normal(size=3), rng.uniform(0, np.pi)), [0.0, 0.0, 0.35]) for _ in range(3)])
    K = intrinsics(150.0, 150.0, 23.5, 23.5)
    warm = Lighting(lights=(Light(position=(0.3, -0.2, 0.0), color=(1.0, 0.8, 0.6)), Light(direction=(0.0, 1.0, 0.5), intensity=0.4)), ambient=0.3)
    dim = Lighting(lights=(Light(direction=(-1.0, 0.0, 0.3), intensity=0.6),), ambient=0.1)
    both = renderer.render_batch(model, K, 48, poses, warm, second_lighting=dim, background=(10, 20, 30))
    first = renderer.render_batch(model, K, 48, poses, warm, background=(10, 20, 30))
    second = renderer.render_batch(model, K, 48, poses, dim, background=(10, 20, 30))
    assert first.rgb2 is None
    assert np.array_equal(both.rgb, first.rgb) and np.array_equal(both.mask, first.mask)
    assert np.array_equal(both.rgb2, second.rgb)
    assert not np.array_equal(both.rgb, both.rgb2)
    assert (both.rgb2[both.mask == 0] == (10, 20, 30)).all()


def test_texture_and_vertex_colours_show_their_colour(renderer):
    K = intrinsics(200.0, 200.0, 31.5, 31.5)
    T = make_transform(np.eye(3), [0, 0, 0.3])
    flat = Lighting.flat()
    textured = renderer.render(K, (64, 64), [(box_model(texture=two_tone_texture()), T)], flat)
    # upright: the texture's top half shows at the top of the image
    assert np.abs(textured.rgb[24, 32].astype(int) - RED).max() <= 2
    assert np.abs(textured.rgb[40, 32].astype(int) - GREEN).max() <= 2
    coloured = renderer.render(K, (64, 64), [(box_model(color=BLUE), T)], flat)
    assert np.abs(coloured.rgb[32, 32].astype(int) - BLUE).max() <= 2
    # with the default headlight a face-on surface is about its albedo, grazing light darker
    lit = renderer.render(K, (64, 64), [(box_model(color=BLUE), T)])
    assert np.abs(lit.rgb[32, 32].astype(int) - BLUE).max() <= 12
    side = Lighting(lights=(Light(direction=(1.0, 0.0, 0.2)),), ambient=0.1)
    dim = renderer.render(K, (64, 64), [(box_model(color=BLUE), T)], side)
    assert dim.rgb[32, 32, 2] < coloured.rgb[32, 32, 2] * 0.6


def test_specular_highlight_from_material(renderer):
    K = intrinsics(200.0, 200.0, 31.5, 31.5)
    T = make_transform(np.eye(3), [0, 0, 0.3])
    light = Lighting(lights=(Light(position=(0.0, 0.0, 0.0), intensity=0.5),), ambient=0.2)
    dull = box_model(color=BLUE)
    shiny = box_model(color=BLUE, specular=0.8, shininess=8.0)
    a = renderer.render(K, (64, 64), [(dull, T)], light).rgb[32, 32].astype(int)
    b = renderer.render(K, (64, 64), [(shiny, T)], light).rgb[32, 32].astype(int)
    assert b[0] > a[0] + 40 and b[1] > a[1] + 40  # a white highlight lifts every channel


def test_lights_keep_their_colour_and_add_up(renderer):
    K = intrinsics(200.0, 200.0, 31.5, 31.5)
    T = make_transform(np.eye(3), [0, 0, 0.3])
    grey = box_model(color=(200, 200, 200))
    off = tuple(Light(direction=(0.0, 0.0, 1.0), intensity=0.0) for _ in range(7))
    last_blue = Lighting(lights=off + (Light(direction=(0.0, 0.0, 1.0), color=(0.0, 0.0, 1.0)),), ambient=0.0)
    assert tuple(renderer.render(K, (64, 64), [(grey, T)], last_blue).rgb[32, 32]) == (0, 0, 200)
    half = Light(direction=(0.0, 0.0, 1.0), intensity=0.5)
    two = renderer.render(K, (64, 64), [(grey, T)], Lighting(lights=(half, half), ambient=0.0)).rgb[32, 32]
    assert np.abs(two.astype(int) - 200).max() <= 2  # two halves light like one full light (linear light)


def test_material_choice_catalog_or_physical(renderer):
    physical = Material(vertex_colors=np.tile(np.array(BLUE, np.uint8), (36, 1)), specular=0.0)
    model = box_model(texture=two_tone_texture(), physical=physical)
    K = intrinsics(200.0, 200.0, 31.5, 31.5)
    T = make_transform(np.eye(3), [0, 0, 0.3])
    cat = renderer.render(K, (64, 64), [(model, T)], Lighting.flat())
    phy = renderer.render(K, (64, 64), [(model, T)], Lighting.flat(), material="physical")
    assert np.abs(cat.rgb[24, 32].astype(int) - RED).max() <= 2
    assert np.abs(phy.rgb[24, 32].astype(int) - BLUE).max() <= 2
    with pytest.raises(ValueError):
        renderer.render(K, (64, 64), [(model, T)], material="nice")


def test_open_mesh_is_seen_from_behind():
    """A single quad whose normal faces away from the camera is still drawn (no culling of open meshes)."""
    vertices = np.array([[-0.05, -0.05, 0], [0.05, -0.05, 0], [0.05, 0.05, 0], [-0.05, 0.05, 0]], np.float32)
    faces = np.array([[0, 1, 2], [0, 2, 3]])
    normals = np.tile([0.0, 0.0, 1.0], (4, 1))
    for order in (faces, faces[:, ::-1]):
        mat = Material(vertex_colors=np.full((4, 3), 150, np.uint8))
        quad = ObjectModel("quad", vertices, order, normals, None, mat, mat)
        with Renderer() as r:
            out = r.render(intrinsics(100, 100, 15.5, 15.5), (32, 32), [(quad, make_transform(np.eye(3), [0, 0, 0.5]))])
        assert out.mask[16, 16] == 1 and abs(out.depth[16, 16] - 0.5) < 1e-5


def test_near_far_planes_and_background():
    K = intrinsics(100.0, 100.0, 15.5, 15.5)
    model = box_model((0.02, 0.02, 0.02))
    with Renderer(near=0.2, far=1.0) as r:
        too_near = r.render(K, (32, 32), [(model, make_transform(np.eye(3), [0, 0, 0.1]))])
        too_far = r.render(K, (32, 32), [(model, make_transform(np.eye(3), [0, 0, 1.5]))])
        inside = r.render(K, (32, 32), [(model, make_transform(np.eye(3), [0, 0, 0.5]))], background=(10, 20, 30))
    assert too_near.mask.max() == 0 and too_far.mask.max() == 0 and too_near.depth.max() == 0
    assert tuple(inside.rgb[0, 0]) == (10, 20, 30) and inside.depth[0, 0] == 0 and inside.mask[0, 0] == 0
    assert inside.mask[16, 16] == 1


def test_models_upload_once_and_framebuffers_are_reused():
    model = box_model(texture=two_tone_texture())
    twin = box_model(texture=two_tone_texture())  # another object with the same content
    K = intrinsics(100.0, 100.0, 15.5, 15.5)
    T = make_transform(np.eye(3), [0, 0, 0.4])
    with Renderer() as r:
        for _ in range(3):
            r.render(K, (32, 32), [(model, T), (twin, T)])
        r.render_batch(model, K, 32, np.stack([T, T]))
        assert r.mesh_uploads == 1 and r.texture_uploads == 1
        r.render(K, (32, 32), [(model, T)], material="physical")  # the same Material object: no new upload
        assert r.mesh_uploads == 1 and r.texture_uploads == 1
        sizes = set(r._framebuffers)
        r.render(K, (32, 32), [(model, T)])
        assert set(r._framebuffers) == sizes
        empty = r.render(K, (32, 32), [])  # the reused framebuffer is cleared, integer mask included
        assert empty.rgb.max() == 0 and empty.depth.max() == 0 and empty.mask.max() == 0
        r.evict(model)
        r.render(K, (32, 32), [(model, T)])
        assert r.mesh_uploads == 2
    with pytest.raises(RuntimeError):
        r.render(K, (32, 32), [(model, T)])


def test_unavailable_names_the_fix(monkeypatch):
    def no_egl(device_index, require):
        raise Exception("eglGetDisplay failed")

    monkeypatch.setattr(render_context, "_create", no_egl)
    with pytest.raises(RendererUnavailable) as info:
        Renderer()
    message = str(info.value)
    assert "apt-get install libegl1 libgl1-mesa-dri" in message
    assert "eglGetDisplay failed" in message


def test_bad_inputs_are_refused(renderer):
    model = box_model()
    with pytest.raises(ValueError):
        renderer.render(np.eye(4), (32, 32), [(model, np.eye(4))])
    with pytest.raises(ValueError):
        renderer.render_batch(model, np.eye(3), 32, np.eye(4))
    with pytest.raises(ValueError):
        Lighting(lights=tuple(Light(direction=(0, 0, 1)) for _ in range(9)))
    with pytest.raises(ValueError):
        Light(position=(0, 0, 0), direction=(0, 0, 1))
    empty = renderer.render_batch(model, np.eye(3), 16, np.zeros((0, 4, 4)))
    assert empty.rgb.shape == (0, 16, 16, 3)


def test_all_255_instance_ids_survive(renderer):
    """Ids are stored as id / 255 in a normalized 8-bit channel; every one must read back exactly."""
    cube = box_model((0.0005, 0.0005, 0.0005))
    K = intrinsics(1000.0, 1000.0, 0.0, 0.0)
    objects = [(cube, make_transform(np.eye(3), [(i % 16) * 0.001, (i // 16) * 0.001, 1.0])) for i in range(255)]
    out = renderer.render(K, (16, 16), objects, Lighting.flat())
    assert np.array_equal(out.mask.ravel()[:255], np.arange(1, 256))
    assert out.mask.ravel()[255] == 0


def test_object_view_is_centred_and_fills_the_image(renderer):
    model = box_model((0.06, 0.04, 0.02))
    out, K, T = render_object_view(renderer, model, size=(64, 48), fill=0.8)
    v, u = np.nonzero(out.mask)
    assert abs(u.mean() - 31.5) < 0.5 and abs(v.mean() - 23.5) < 0.5
    assert np.allclose(T[:3, :3], np.eye(3)) and K[0, 0] == 64.0
    # the front face, 6 cm wide at depth z - 1 cm, spans f · 0.06 / (z - 0.01) pixels
    width_px = u.max() - u.min() + 1
    expected = 64.0 * 0.06 / (T[2, 3] - 0.01)
    assert abs(width_px - expected) <= 1.5
