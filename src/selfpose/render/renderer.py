"""The system's renderer: RGB, metric depth and instance masks of object models, from K.

What the system draws is what it knows of the objects (their catalog look,
:class:`~selfpose.objects.model.Material`), seen through a pinhole camera with
intrinsics K in the OpenCV convention: pixel (u, v) has its centre at integer
coordinates, row 0 is the top of the image, and a camera-frame point
(x, y, z) lands at (fx·x/z + s·y/z + cx, fy·y/z + cy).

How K becomes OpenGL clip space (w_clip = z, the camera-frame depth)::

    x_clip = (2 fx / W) x + (2 s / W) y + (2 (cx + ½) / W − 1) z
    y_clip =                (2 fy / H) y + (2 (cy + ½) / H − 1) z

The ½ moves OpenCV's pixel centres (integers) to OpenGL's (half-integers).
y is not flipped: image row v is framebuffer row v, so the read-back needs no
flip, and the triangles' winding is mirrored (front faces are clockwise).

Depth is not read from the depth buffer, whose values are non-linear in z:
the fragment shader writes its interpolated camera-frame z (exact for planar
triangles under perspective-correct interpolation) into an R32F attachment,
beside RGBA8 colour and an 8-bit instance id; each is read straight into the
returned array.

Batched mode draws N views of one model into tiles of one framebuffer with a
single instanced draw: each instance carries its pose and RoI intrinsics, the
vertex shader maps its RoI's clip space into its tile, and four clip distances
cut every instance at its tile's border, so neighbouring views never bleed into
each other. The tiles are stacked in one column, so the framebuffer's rows are
already the (N, h, w) layout of the result and the read-back needs no
reshuffling (measured: de-interleaving a tile grid in numpy cost 7× the
read-back itself). GPU state (meshes, textures, framebuffers) is uploaded once
and cached by the model's content hash.
"""

from __future__ import annotations

from collections import OrderedDict
from collections.abc import Sequence
from dataclasses import dataclass
from typing import Literal

import numpy as np

from selfpose.objects.model import Material, ObjectModel
from selfpose.render.context import create_context, is_software_renderer
from selfpose.render.lights import MAX_LIGHTS, Lighting

MaterialChoice = Literal["catalog", "physical"]

_GL_CLIP_DISTANCE0 = 0x3000
_INSTANCE_FLOATS = 20  # three rows of [R | t], (ax, ay, bx, by), (skew, 0, 0, 0)
_MAX_OBJECTS_PER_FRAME = 255  # the instance id is an 8-bit attachment

_VERTEX_SHADER = """
#version 330 core
in vec3 in_position;
#ifndef GEOMETRY
in vec3 in_normal;
#ifdef TEXTURED
in vec2 in_uv;
out vec2 v_uv;
#else
in vec3 in_color;
out vec3 v_color;
#endif
#endif
// per instance: T_cam_obj as three rows, and the RoI's K as clip-space factors
in vec4 in_T0;
in vec4 in_T1;
in vec4 in_T2;
in vec4 in_proj;   // (2fx/W, 2fy/H, 2(cx+.5)/W - 1, 2(cy+.5)/H - 1)
in vec4 in_extra;  // (2s/W, 0, 0, 0)

uniform float u_tiles;     // tiles stacked from the top down, one per instance
uniform vec2 u_depth_map;  // z_clip = a z + b, mapping [near, far] to [-1, 1]

out vec3 v_pos_cam;
#ifndef GEOMETRY
out vec3 v_normal_cam;
#endif

void main() {
    vec4 p = vec4(in_position, 1.0);
    vec3 pc = vec3(dot(in_T0, p), dot(in_T1, p), dot(in_T2, p));
    v_pos_cam = pc;
#ifndef GEOMETRY
    v_normal_cam = vec3(dot(in_T0.xyz, in_normal), dot(in_T1.xyz, in_normal), dot(in_T2.xyz, in_normal));
#ifdef TEXTURED
    v_uv = in_uv;
#else
    v_color = in_color;
#endif
#endif
    float x = in_proj.x * pc.x + in_extra.x * pc.y + in_proj.z * pc.z;
    float y = in_proj.y * pc.y + in_proj.w * pc.z;
    float w = pc.z;
    gl_ClipDistance[0] = w + x;
    gl_ClipDistance[1] = w - x;
    gl_ClipDistance[2] = w + y;
    gl_ClipDistance[3] = w - y;
    float scale = 1.0 / u_tiles;
    y = y * scale + w * ((2.0 * float(gl_InstanceID) + 1.0) * scale - 1.0);
    gl_Position = vec4(x, y, u_depth_map.x * pc.z + u_depth_map.y, w);
}
"""

_FRAGMENT_SHADER = """
#version 330 core
#define MAX_LIGHTS %(max_lights)d
in vec3 v_pos_cam;
in vec3 v_normal_cam;
#ifdef TEXTURED
in vec2 v_uv;
uniform sampler2D u_texture;
#else
in vec3 v_color;
#endif
uniform vec3 u_ambient;
uniform int u_num_lights;
uniform vec4 u_light_vec[MAX_LIGHTS];       // xyz position (w = 1) or travel direction (w = 0)
uniform vec3 u_light_radiance[MAX_LIGHTS];
// a second lighting, shaded into attachment 3 when u_num_lights2 >= 0 (same geometry, one pass)
uniform vec3 u_ambient2;
uniform int u_num_lights2;
uniform vec4 u_light_vec2[MAX_LIGHTS];
uniform vec3 u_light_radiance2[MAX_LIGHTS];
uniform float u_specular;
uniform float u_shininess;
uniform float u_instance_id;  // 1..255, stored in a normalized 8-bit attachment as id / 255

layout(location = 0) out vec4 f_color;
layout(location = 1) out float f_depth;
layout(location = 2) out float f_mask;
layout(location = 3) out vec4 f_color2;

vec3 srgb_to_linear(vec3 c) {
    return mix(c / 12.92, pow((c + 0.055) / 1.055, vec3(2.4)), step(vec3(0.04045), c));
}
vec3 linear_to_srgb(vec3 c) {
    return mix(c * 12.92, 1.055 * pow(c, vec3(1.0 / 2.4)) - 0.055, step(vec3(0.0031308), c));
}

vec4 shade(vec3 albedo, vec3 N, vec3 V, vec3 ambient, int num_lights, vec4 light_vec[MAX_LIGHTS], vec3 radiance[MAX_LIGHTS]) {
    vec3 diffuse = ambient;
    vec3 highlight = vec3(0.0);
    for (int i = 0; i < num_lights; ++i) {
        vec3 L = light_vec[i].w > 0.5 ? normalize(light_vec[i].xyz - v_pos_cam) : -light_vec[i].xyz;
        float ndl = dot(N, L);
        if (ndl > 0.0) {
            diffuse += radiance[i] * ndl;
            vec3 R = reflect(-L, N);
            highlight += radiance[i] * (u_specular * pow(max(dot(R, V), 0.0), u_shininess));
        }
    }
    return vec4(linear_to_srgb(clamp(albedo * diffuse + highlight, 0.0, 1.0)), 1.0);
}

void main() {
#ifdef TEXTURED
    vec3 albedo = srgb_to_linear(texture(u_texture, vec2(v_uv.x, 1.0 - v_uv.y)).rgb);
#else
    vec3 albedo = srgb_to_linear(v_color);
#endif
    vec3 V = normalize(-v_pos_cam);
    vec3 N = normalize(v_normal_cam);
    if (dot(N, V) < 0.0) N = -N;  // two-sided: open meshes show their inside
    f_color = shade(albedo, N, V, u_ambient, u_num_lights, u_light_vec, u_light_radiance);
    f_color2 = vec4(0.0);
    if (u_num_lights2 >= 0) f_color2 = shade(albedo, N, V, u_ambient2, u_num_lights2, u_light_vec2, u_light_radiance2);
    f_depth = v_pos_cam.z;
    f_mask = u_instance_id / 255.0;
}
"""

# depth and instance id alone (Renderer.render's colour=False): no texture, no lighting per pixel
_GEOMETRY_FRAGMENT_SHADER = """
#version 330 core
in vec3 v_pos_cam;
uniform float u_instance_id;
layout(location = 1) out float f_depth;
layout(location = 2) out float f_mask;

void main() {
    f_depth = v_pos_cam.z;
    f_mask = u_instance_id / 255.0;
}
"""


@dataclass(frozen=True)
class RenderOutput:
    """Images of one rendering (leading N for batched renders).

    Attributes:
        rgb: (..., H, W, 3) uint8 sRGB; background where nothing was drawn (None from ``render(..., colour=False)``).
        depth: (..., H, W) float32, camera-frame z in metres; 0 where nothing was drawn.
        mask: (..., H, W) uint8 instance ids: 0 background, i + 1 for the i-th object
            of :meth:`Renderer.render`'s list; 1 for the object of :meth:`Renderer.render_batch`.
        rgb2: like ``rgb``, under :meth:`Renderer.render_batch`'s ``second_lighting``; else None.
    """

    rgb: np.ndarray | None
    depth: np.ndarray
    mask: np.ndarray
    rgb2: np.ndarray | None = None


@dataclass
class _GpuMesh:
    vbo: object
    ibo: object
    textured: bool
    closed: bool


@dataclass
class _GpuMaterial:
    vao: object
    texture: object | None
    color_vbo: object | None
    specular: float
    shininess: float


def _clip_factors(K: np.ndarray, width: int, height: int) -> np.ndarray:
    """Per-view clip-space factors (N, 8) from intrinsics K (N, 3, 3) in pixels for a W×H image."""
    fx, s, cx = K[:, 0, 0], K[:, 0, 1], K[:, 0, 2]
    fy, cy = K[:, 1, 1], K[:, 1, 2]
    out = np.zeros((len(K), 8), dtype=np.float64)
    out[:, 0] = 2.0 * fx / width
    out[:, 1] = 2.0 * fy / height
    out[:, 2] = 2.0 * (cx + 0.5) / width - 1.0
    out[:, 3] = 2.0 * (cy + 0.5) / height - 1.0
    out[:, 4] = 2.0 * s / width
    return out


def _fill_background(out: RenderOutput, background: tuple[int, int, int]) -> None:
    if any(background):
        for rgb in (out.rgb, out.rgb2):
            if rgb is not None:
                rgb[out.mask == 0] = np.asarray(background, dtype=np.uint8)


def _closed_outward(model: ObjectModel) -> bool:
    """True when the mesh is closed, consistently wound and encloses positive volume (normals out).

    Only then does back-face culling leave every pixel unchanged. UV and normal
    seams duplicate vertices, so positions are merged first.
    """
    import trimesh

    mesh = trimesh.Trimesh(model.vertices, model.faces, process=False)
    mesh.merge_vertices(merge_tex=True, merge_norm=True)
    return bool(mesh.is_watertight and mesh.is_winding_consistent and mesh.volume > 0)


def _check_K(K: np.ndarray, n: int | None) -> np.ndarray:
    K = np.asarray(K, dtype=np.float64)
    if K.shape == (3, 3):
        K = K[None]
    if K.ndim != 3 or K.shape[1:] != (3, 3):
        raise ValueError(f"K must be (3, 3) or (N, 3, 3), got {K.shape}")
    if n is not None and len(K) not in (1, n):
        raise ValueError(f"K holds {len(K)} matrices for {n} views")
    if not np.all(np.isfinite(K)) or np.any(K[:, 0, 0] <= 0) or np.any(K[:, 1, 1] <= 0):
        raise ValueError("K must be finite with positive focal lengths")
    if not np.allclose(K[:, 2], [0.0, 0.0, 1.0]) or not np.allclose(K[:, 1, 0], 0.0):
        raise ValueError("K must be upper triangular with last row (0, 0, 1)")
    return K


def _check_size(size: int | Sequence[int], what: str) -> tuple[int, int]:
    if np.ndim(size) == 0:
        size = (int(size), int(size))
    w, h = (int(x) for x in size)
    if w <= 0 or h <= 0:
        raise ValueError(f"{what} must be positive (W, H), got {size!r}")
    return w, h


class Renderer:
    """Offscreen OpenGL renderer of :class:`ObjectModel` s, one context for its lifetime.

    Not thread-safe: use one renderer per thread, and create it in the process
    that uses it (an EGL context does not survive a fork, e.g. into data-loader
    workers). Every call makes its context current and restores the previous
    one, so several renderers (or other GL users) can live in one process. Use
    as a context manager, or call :meth:`release`, to free the GL resources.

    Args:
        near, far: clip planes in metres (camera-frame z); geometry outside is not drawn.
        cull_back_faces: skip triangles facing away from the camera (about 1.5–2× faster
            on a CPU). ``None`` (default) culls for meshes that are closed with outward
            winding (checked once per model), where it changes no pixel, and draws both
            sides of open meshes; ``True``/``False`` force it.
        max_views_per_draw: views per instanced draw in :meth:`render_batch` (larger N is
            chunked); also capped by the GL's largest framebuffer height over the RoI height.
        device_index: EGL device; ``None`` takes the first GPU, else the software rasterizer.
        context: an existing ``moderngl.Context`` to draw with (not released by :meth:`release`).
    """

    def __init__(
        self,
        *,
        near: float = 0.05,
        far: float = 5.0,
        cull_back_faces: bool | None = None,
        max_views_per_draw: int = 256,
        device_index: int | None = None,
        context=None,
    ) -> None:
        if not 0.0 < near < far:
            raise ValueError(f"need 0 < near < far, got near={near}, far={far}")
        if max_views_per_draw < 1:
            raise ValueError("max_views_per_draw must be >= 1")
        self.near = float(near)
        self.far = float(far)
        self.cull_back_faces = cull_back_faces
        self.max_views_per_draw = int(max_views_per_draw)
        self._owns_context = context is None
        self._ctx = create_context(device_index) if context is None else context
        self._released = False
        info = self._ctx.info
        self.max_framebuffer_side = int(
            min(info["GL_MAX_RENDERBUFFER_SIZE"], info["GL_MAX_TEXTURE_SIZE"], *info["GL_MAX_VIEWPORT_DIMS"])
        )
        self.mesh_uploads = 0
        """How many meshes were uploaded to the GPU (the cache keeps this at one per model)."""
        self.texture_uploads = 0
        """How many materials (texture or vertex colours) were uploaded."""

        self._meshes: dict[str, _GpuMesh] = {}
        self._materials: dict[tuple[str, str], _GpuMaterial] = {}
        self._framebuffers: OrderedDict[tuple[int, int, bool], tuple[object, ...]] = OrderedDict()
        with self._ctx:
            self._programs = {
                textured: self._ctx.program(
                    vertex_shader=self._source(_VERTEX_SHADER, textured),
                    fragment_shader=self._source(_FRAGMENT_SHADER % {"max_lights": MAX_LIGHTS}, textured),
                )
                for textured in (True, False)
            }
            self._geometry_program = self._ctx.program(vertex_shader=_VERTEX_SHADER.replace("#version 330 core\n", "#version 330 core\n#define GEOMETRY\n"),
                                                       fragment_shader=_GEOMETRY_FRAGMENT_SHADER)
            self._geometry_vaos: dict[str, object] = {}
            self._instance_capacity = max(self.max_views_per_draw, 1)
            self._instances = self._ctx.buffer(reserve=self._instance_capacity * _INSTANCE_FLOATS * 4, dynamic=True)

    @staticmethod
    def _source(source: str, textured: bool) -> str:
        version = "#version 330 core\n"
        return source.replace(version, version + "#define TEXTURED\n") if textured else source

    # -- information --------------------------------------------------------------------------

    @property
    def info(self) -> dict[str, str]:
        """The context's ``GL_RENDERER``, ``GL_VENDOR`` and ``GL_VERSION`` strings."""
        return {k: str(self._ctx.info[k]) for k in ("GL_RENDERER", "GL_VENDOR", "GL_VERSION")}

    @property
    def is_software(self) -> bool:
        """True when drawing on the CPU (Mesa llvmpipe)."""
        return is_software_renderer(self.info["GL_RENDERER"])

    # -- public drawing ------------------------------------------------------------------------

    def render(
        self,
        K: np.ndarray,
        size: tuple[int, int],
        objects: Sequence[tuple[ObjectModel, np.ndarray]],
        lighting: Lighting | None = None,
        *,
        material: MaterialChoice = "catalog",
        background: tuple[int, int, int] = (0, 0, 0),
        colour: bool = True,
    ) -> RenderOutput:
        """Render a frame of several objects.

        Args:
            K: (3, 3) intrinsics in pixels (OpenCV: pixel centres at integers).
            size: image size (W, H) in pixels.
            objects: (model, T_cam_obj) pairs; T_cam_obj (4, 4) rigid, metres, maps
                object-frame points into the camera frame.
            lighting: lights in the camera frame; default: a headlight plus ambient.
            material: ``"catalog"`` (what the system knows) or ``"physical"`` (what the world shows).
            background: sRGB colour (0–255) of empty pixels.
            colour: False draws depth and mask alone (rgb None): the same pixels of both,
                without texturing and lighting (on llvmpipe about half the time of a frame).

        Returns:
            RenderOutput with rgb (H, W, 3) uint8, depth (H, W) float32 metres (0 empty),
            mask (H, W) uint8 with i + 1 for ``objects[i]``.
        """
        self._check_live()
        K = _check_K(K, None)
        width, height = _check_size(size, "size")
        objects = list(objects)
        if len(objects) > _MAX_OBJECTS_PER_FRAME:
            raise ValueError(f"at most {_MAX_OBJECTS_PER_FRAME} objects per frame, got {len(objects)}")
        poses = []
        for index, (_, T_cam_obj) in enumerate(objects):
            T = np.asarray(T_cam_obj, dtype=np.float64)
            if T.shape != (4, 4):
                raise ValueError(f"T_cam_obj of object {index} must be (4, 4), got {T.shape}")
            poses.append(T)
        instance = np.zeros((1, _INSTANCE_FLOATS), dtype=np.float32)
        instance[0, 12:20] = _clip_factors(K, width, height)[0]
        out = RenderOutput(
            rgb=np.empty((height, width, 3), dtype=np.uint8) if colour else None,
            depth=np.empty((height, width), dtype=np.float32),
            mask=np.empty((height, width), dtype=np.uint8),
        )
        with self._ctx:
            fbo = self._begin(width, height)
            for index, ((model, _), T) in enumerate(zip(objects, poses)):
                instance[0, :12] = T[:3].reshape(12)
                if colour:
                    self._draw(model, material, instance, lighting, tiles=1, instance_id=index + 1)
                else:
                    self._draw_geometry(model, instance, instance_id=index + 1)
            self._read(fbo, width, height, out.rgb, out.depth, out.mask)
        if colour:
            _fill_background(out, background)
        return out

    def render_batch(
        self,
        model: ObjectModel,
        K: np.ndarray,
        roi_size: int | tuple[int, int],
        poses: np.ndarray,
        lighting: Lighting | None = None,
        *,
        material: MaterialChoice = "catalog",
        background: tuple[int, int, int] = (0, 0, 0),
        second_lighting: Lighting | None = None,
    ) -> RenderOutput:
        """Render N views of one model into N RoI images, ``max_views_per_draw`` per instanced draw.

        Args:
            model: the object.
            K: (3, 3) or (N, 3, 3) intrinsics of the RoI images in pixels.
            roi_size: RoI size (w, h) in pixels, or one int for square RoIs.
            poses: (N, 4, 4) T_cam_obj per view, metres.
            lighting: lights in the camera frame, shared by all views.
            material: ``"catalog"`` or ``"physical"``.
            background: sRGB colour (0–255) of empty pixels.
            second_lighting: also shade every view under these lights, in the same pass
                (``rgb2``; the same images as a second call with this lighting, for the
                cost of shading alone: geometry and rasterization are shared).

        Returns:
            RenderOutput with rgb (N, h, w, 3) uint8, depth (N, h, w) float32 metres,
            mask (N, h, w) uint8 (1 on the object), and with ``second_lighting`` rgb2
            (N, h, w, 3) uint8. Identical to N calls of :meth:`render`.
        """
        self._check_live()
        poses = np.asarray(poses, dtype=np.float64)
        if poses.ndim != 3 or poses.shape[1:] != (4, 4):
            raise ValueError(f"poses must be (N, 4, 4), got {poses.shape}")
        n = len(poses)
        K = _check_K(K, n)
        w, h = _check_size(roi_size, "roi_size")
        per_draw = self.views_per_draw((w, h))
        out = RenderOutput(
            rgb=np.empty((n, h, w, 3), dtype=np.uint8),
            depth=np.empty((n, h, w), dtype=np.float32),
            mask=np.empty((n, h, w), dtype=np.uint8),
            rgb2=np.empty((n, h, w, 3), dtype=np.uint8) if second_lighting is not None else None,
        )
        if n == 0:
            return out
        instances = np.zeros((n, _INSTANCE_FLOATS), dtype=np.float32)
        instances[:, :12] = poses[:, :3].reshape(n, 12)
        instances[:, 12:20] = _clip_factors(K, w, h)
        # framebuffer heights in powers of two of tiles: few sizes to keep, and small N stays cheap
        # (llvmpipe's cost grows with the framebuffer, not only with what is drawn)
        tiles = min(per_draw, 1 << (min(n, per_draw) - 1).bit_length())
        with self._ctx:
            for start in range(0, n, per_draw):
                stop = min(start + per_draw, n)
                fbo = self._begin(w, tiles * h, second_colour=second_lighting is not None)
                self._draw(model, material, instances[start:stop], lighting, tiles=tiles, instance_id=1, second_lighting=second_lighting)
                rgb2 = out.rgb2[start:stop] if out.rgb2 is not None else None
                self._read(fbo, w, (stop - start) * h, out.rgb[start:stop], out.depth[start:stop], out.mask[start:stop], rgb2)
        _fill_background(out, background)
        return out

    def views_per_draw(self, roi_size: int | tuple[int, int]) -> int:
        """How many RoIs of ``roi_size`` (w, h) pixels :meth:`render_batch` draws per instanced draw."""
        w, h = _check_size(roi_size, "roi_size")
        if w > self.max_framebuffer_side or h > self.max_framebuffer_side:
            raise ValueError(f"RoI {w}x{h} exceeds the largest framebuffer side {self.max_framebuffer_side}")
        return max(1, min(self.max_views_per_draw, self.max_framebuffer_side // h))

    # -- resources -----------------------------------------------------------------------------

    def evict(self, model: ObjectModel) -> None:
        """Free the GPU copies of ``model`` (mesh and both materials)."""
        self._check_live()
        key = model.content_hash
        with self._ctx:
            for which in ("catalog", "physical"):
                gm = self._materials.pop((key, which), None)
                if gm is not None:
                    for obj in (gm.vao, gm.texture, gm.color_vbo):
                        if obj is not None:
                            obj.release()
            vao = self._geometry_vaos.pop(key, None)
            if vao is not None:
                vao.release()
            mesh = self._meshes.pop(key, None)
            if mesh is not None:
                mesh.vbo.release()
                mesh.ibo.release()

    def release(self) -> None:
        """Free every GL resource, and the context if the renderer created it. Idempotent."""
        if self._released:
            return
        self._released = True
        with self._ctx:
            for gm in self._materials.values():
                for obj in (gm.vao, gm.texture, gm.color_vbo):
                    if obj is not None:
                        obj.release()
            for vao in self._geometry_vaos.values():
                vao.release()
            for mesh in self._meshes.values():
                mesh.vbo.release()
                mesh.ibo.release()
            for entry in self._framebuffers.values():
                for obj in entry:
                    obj.release()
            self._instances.release()
            for program in (*self._programs.values(), self._geometry_program):
                program.release()
        self._materials.clear()
        self._geometry_vaos.clear()
        self._meshes.clear()
        self._framebuffers.clear()
        if self._owns_context:
            self._ctx.release()

    def __enter__(self) -> Renderer:
        return self

    def __exit__(self, *exc) -> None:
        self.release()

    # -- internals -----------------------------------------------------------------------------

    def _check_live(self) -> None:
        if self._released:
            raise RuntimeError("this Renderer was released; create a new one")

    def _begin(self, width: int, height: int, second_colour: bool = False):
        """Bind (creating once per size) and clear a framebuffer of width × height pixels.

        ``second_colour`` adds the attachment of a second lighting (left out
        otherwise: every attachment costs llvmpipe time per pixel).
        """
        key = (width, height, second_colour)
        entry = self._framebuffers.get(key)
        if entry is None:
            attachments = (
                self._ctx.texture((width, height), 4),  # sRGB colour
                self._ctx.texture((width, height), 1, dtype="f4"),  # camera z, metres
                # instance id as an 8-bit normalized channel: integer attachments are not defined for glClear
                self._ctx.texture((width, height), 1),
            ) + ((self._ctx.texture((width, height), 4),) if second_colour else ())  # sRGB colour, second lighting
            depth = self._ctx.depth_renderbuffer((width, height))
            fbo = self._ctx.framebuffer(color_attachments=list(attachments), depth_attachment=depth)
            entry = (fbo, *attachments, depth)
            self._framebuffers[key] = entry
            while len(self._framebuffers) > 10:  # keep the sizes in use: a frame size, RoI tile stacks
                _, old = self._framebuffers.popitem(last=False)
                for obj in old:
                    obj.release()
        else:
            self._framebuffers.move_to_end(key)
        fbo = entry[0]
        fbo.use()
        fbo.viewport = (0, 0, width, height)
        fbo.clear(0.0, 0.0, 0.0, 0.0, depth=1.0)
        self._ctx.enable(self._ctx.DEPTH_TEST)
        self._ctx.front_face = "cw"  # y is not flipped, so the winding is mirrored
        self._ctx.cull_face = "back"
        for i in range(4):
            self._ctx.enable_direct(_GL_CLIP_DISTANCE0 + i)
        return fbo

    @staticmethod
    def _read(fbo, width: int, height: int, rgb: np.ndarray | None, depth: np.ndarray, mask: np.ndarray, rgb2: np.ndarray | None = None) -> None:
        """Read the region (0, 0, width, height) into contiguous arrays of height·width pixels (no colour where ``rgb`` is None)."""
        viewport = (0, 0, width, height)
        if rgb is not None:
            fbo.read_into(rgb, viewport=viewport, components=3, attachment=0)
        fbo.read_into(depth, viewport=viewport, components=1, attachment=1, dtype="f4")
        fbo.read_into(mask, viewport=viewport, components=1, attachment=2)
        if rgb2 is not None:
            fbo.read_into(rgb2, viewport=viewport, components=3, attachment=3)

    def _mesh(self, model: ObjectModel) -> _GpuMesh:
        key = model.content_hash
        mesh = self._meshes.get(key)
        if mesh is None:
            parts = [model.vertices, model.normals] + ([model.uv] if model.uv is not None else [])
            data = np.ascontiguousarray(np.concatenate(parts, axis=1), dtype=np.float32)
            mesh = _GpuMesh(
                vbo=self._ctx.buffer(data.tobytes()),
                ibo=self._ctx.buffer(np.ascontiguousarray(model.faces, dtype=np.uint32).tobytes()),
                textured=model.uv is not None,
                closed=_closed_outward(model),
            )
            self._meshes[key] = mesh
            self.mesh_uploads += 1
        return mesh

    def _material(self, model: ObjectModel, which: MaterialChoice) -> _GpuMaterial:
        if which not in ("catalog", "physical"):
            raise ValueError(f"material must be 'catalog' or 'physical', got {which!r}")
        if which == "physical" and model.physical is model.catalog:
            which = "catalog"  # one upload when the world shows what the catalog knows
        key = (model.content_hash, which)
        gm = self._materials.get(key)
        if gm is not None:
            return gm
        mat: Material = getattr(model, which)
        mesh = self._mesh(model)
        texture = color_vbo = None
        if mat.texture is not None:
            program = self._programs[True]
            tex = np.ascontiguousarray(mat.texture)
            texture = self._ctx.texture((tex.shape[1], tex.shape[0]), 3, tex.tobytes(), alignment=1)
            texture.build_mipmaps()
            texture.filter = (self._ctx.LINEAR_MIPMAP_LINEAR, self._ctx.LINEAR)
            texture.repeat_x = texture.repeat_y = False
            content = [(mesh.vbo, "3f 3f 2f", "in_position", "in_normal", "in_uv")]
        else:
            program = self._programs[False]
            colors = np.ascontiguousarray(mat.vertex_colors, dtype=np.float32) / np.float32(255.0)
            color_vbo = self._ctx.buffer(colors.tobytes())
            stride = "3f 3f 2x4" if mesh.textured else "3f 3f"
            content = [(mesh.vbo, stride, "in_position", "in_normal"), (color_vbo, "3f", "in_color")]
        content.append((self._instances, "4f 4f 4f 4f 4f/i", "in_T0", "in_T1", "in_T2", "in_proj", "in_extra"))
        vao = self._ctx.vertex_array(program, content, index_buffer=mesh.ibo, index_element_size=4)
        gm = _GpuMaterial(vao=vao, texture=texture, color_vbo=color_vbo, specular=mat.specular, shininess=mat.shininess)
        self._materials[key] = gm
        self.texture_uploads += 1
        return gm

    def _draw(
        self,
        model: ObjectModel,
        which: MaterialChoice,
        instances: np.ndarray,
        lighting: Lighting | None,
        tiles: int,
        instance_id: int,
        second_lighting: Lighting | None = None,
    ) -> None:
        gm = self._material(model, which)
        self._cull(self._meshes[model.content_hash])
        count = len(instances)
        if count > self._instance_capacity:
            self._instance_capacity = count
            self._instances.orphan(count * _INSTANCE_FLOATS * 4)
        self._instances.write(np.ascontiguousarray(instances, dtype=np.float32).tobytes())
        program = gm.vao.program
        program["u_tiles"].value = float(tiles)
        program["u_depth_map"].value = self._depth_map()
        _set_lighting(program, "", Lighting() if lighting is None else lighting)
        if second_lighting is not None:
            _set_lighting(program, "2", second_lighting)
        else:
            program["u_num_lights2"].value = -1
        program["u_specular"].value = float(gm.specular)
        program["u_shininess"].value = max(float(gm.shininess), 1e-3)  # GLSL pow(0, 0) is undefined
        program["u_instance_id"].value = float(instance_id)
        if gm.texture is not None:
            gm.texture.use(location=0)
            program["u_texture"].value = 0
        gm.vao.render(instances=count)

    def _draw_geometry(self, model: ObjectModel, instance: np.ndarray, instance_id: int) -> None:
        """Draw one instance of ``model`` (one frame: a single tile) into the depth and mask attachments only."""
        mesh = self._mesh(model)
        vao = self._geometry_vaos.get(model.content_hash)
        if vao is None:
            stride = "3f 3x4 2x4" if mesh.textured else "3f 3x4"
            content = [(mesh.vbo, stride, "in_position"), (self._instances, "4f 4f 4f 4f 4f/i", "in_T0", "in_T1", "in_T2", "in_proj", "in_extra")]
            vao = self._geometry_vaos[model.content_hash] = self._ctx.vertex_array(self._geometry_program, content, index_buffer=mesh.ibo, index_element_size=4)
        self._cull(mesh)
        self._instances.write(np.ascontiguousarray(instance, dtype=np.float32).tobytes())
        program = self._geometry_program
        program["u_tiles"].value = 1.0
        program["u_depth_map"].value = self._depth_map()
        program["u_instance_id"].value = float(instance_id)
        vao.render(instances=1)

    def _cull(self, mesh: _GpuMesh) -> None:
        """Back-face culling on for a closed, outward-wound mesh (or as ``cull_back_faces`` forces), off otherwise."""
        cull = mesh.closed if self.cull_back_faces is None else self.cull_back_faces
        if cull:
            self._ctx.enable(self._ctx.CULL_FACE)
        else:
            self._ctx.disable(self._ctx.CULL_FACE)

    def _depth_map(self) -> tuple[float, float]:
        """(a, b) of z_clip = a z + b, mapping [near, far] to [-1, 1]."""
        return (self.far + self.near) / (self.far - self.near), -2.0 * self.far * self.near / (self.far - self.near)


def _set_lighting(program, suffix: str, lighting: Lighting) -> None:
    """Upload ``lighting`` to the fragment shader's lights ``u_*`` (suffix "") or ``u_*2`` (suffix "2")."""
    vec = np.zeros((MAX_LIGHTS, 4), dtype=np.float32)
    radiance = np.zeros((MAX_LIGHTS, 3), dtype=np.float32)
    for i, light in enumerate(lighting.lights):
        vec[i] = (*light.position, 1.0) if light.position is not None else (*light.direction, 0.0)
        radiance[i] = light.radiance
    program[f"u_ambient{suffix}"].value = lighting.ambient
    program[f"u_num_lights{suffix}"].value = len(lighting.lights)
    program[f"u_light_vec{suffix}"].write(vec.tobytes())
    program[f"u_light_radiance{suffix}"].write(radiance.tobytes())


def render_object_view(
    renderer: Renderer,
    model: ObjectModel,
    rotation: np.ndarray | None = None,
    *,
    size: int | tuple[int, int] = 128,
    fill: float = 0.8,
    lighting: Lighting | None = None,
    material: MaterialChoice = "catalog",
    background: tuple[int, int, int] = (0, 0, 0),
) -> tuple[RenderOutput, np.ndarray, np.ndarray]:
    """One centred view of ``model``: its bounding-box centre on the optical axis, its diameter ``fill`` of the image.

    The camera has fx = fy = image width (about 53° horizontal field of view) and
    the principal point at the image centre. ``rotation`` (3, 3) is R_cam_obj
    (identity: the object's z axis points away from the camera).

    Returns:
        (RenderOutput, K (3, 3) in pixels, T_cam_obj (4, 4) in metres).
    """
    w, h = _check_size(size, "size")
    R = np.eye(3) if rotation is None else np.asarray(rotation, dtype=np.float64)
    focal = float(w)
    distance = focal * model.diameter / (fill * min(w, h))
    centre = (model.vertices.max(0) + model.vertices.min(0)).astype(np.float64) / 2.0
    T = np.eye(4)
    T[:3, :3] = R
    T[:3, 3] = np.array([0.0, 0.0, distance]) - R @ centre
    K = np.array([[focal, 0.0, (w - 1) / 2.0], [0.0, focal, (h - 1) / 2.0], [0.0, 0.0, 1.0]])
    if not (renderer.near < distance - model.diameter / 2 and distance + model.diameter / 2 < renderer.far):
        raise ValueError(f"{model.name}: a view at {distance:.3f} m does not fit the renderer's near/far planes")
    out = renderer.render(K, (w, h), [(model, T)], lighting, material=material, background=background)
    return out, K, T
