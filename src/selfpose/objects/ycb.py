"""The paper's 20 YCB objects as procedural proxies: specs, shapes, textures and materials.

Each proxy is built from the primitives in :mod:`selfpose.objects.shapes` to the
object's published size (or, where the real scan's envelope differs, the scan's;
see ``shared/ycb_objects.md``), painted by :mod:`selfpose.objects.textures`, and
given two looks: ``catalog`` (what the system's model shows) and ``physical``
(what the simulated world shows). They differ exactly where the paper reports a
gap between the real objects and their models: textureless objects whose scans
carry baked-in blotches, metal that reflects, and labels changed by a product
update.

Model frame: origin at the centre of the bounding box, z up in the object's usual
rest pose (cans and boxes stand, boxes with their longest side vertical; banana,
scissors, marker and clamp lie flat), so ``model.extents == spec.size``.

Bump :data:`GENERATOR_VERSION` whenever a shape, texture or material changes:
catalog caches are keyed by it.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass

import numpy as np

from selfpose.objects import shapes as S
from selfpose.objects import textures as T
from selfpose.objects.model import Material, ObjectModel, Symmetry
from selfpose.objects.shapes import UNIT_RECT, UVMesh, UVRect

GENERATOR_VERSION = "ycb-proxy-2"

YCB_NAMES: tuple[str, ...] = (
    "master_chef_can",
    "cracker_box",
    "sugar_box",
    "tomato_soup_can",
    "mustard_bottle",
    "tuna_fish_can",
    "pudding_box",
    "gelatin_box",
    "potted_meat_can",
    "banana",
    "pitcher_base",
    "bleach_cleanser",
    "bowl",
    "mug",
    "power_drill",
    "wood_block",
    "scissors",
    "large_marker",
    "extra_large_clamp",
    "foam_brick",
)

# How the simulated world's object differs from its model (the paper's Table I discussion).
NO_DIFFERENCE = "none"
TEXTURELESS = "textureless"
METAL_REFLECTIONS = "metal_reflections"
PRODUCT_UPDATE = "product_update"
SMALL_IN_IMAGE = "small_in_image"


@dataclass(frozen=True)
class YcbSpec:
    """Published facts of one YCB object, as the proxy uses them.

    size: (x, y, z) extents of the model in metres along its own axes (z up in the
    rest pose); where ``ycb_objects.md`` gives a scan envelope, that one.
    mass: kilograms (YCB's published mass). world_difference: one of the
    module's ``NO_DIFFERENCE``, ``TEXTURELESS``, ``METAL_REFLECTIONS``,
    ``PRODUCT_UPDATE``, ``SMALL_IN_IMAGE``.
    """

    name: str
    ycb_id: str
    size: tuple[float, float, float]
    mass: float
    symmetry: Symmetry
    world_difference: str
    note: str = ""

    @property
    def full_name(self) -> str:
        """The YCB folder name, e.g. ``"005_tomato_soup_can"``."""
        return f"{self.ycb_id}_{self.name}"


_N, _A, _D = Symmetry.NONE, Symmetry.AXIAL, Symmetry.DISCRETE

_SPECS: dict[str, YcbSpec] = {
    s.name: s
    for s in (
        YcbSpec("master_chef_can", "002", (0.102, 0.102, 0.140), 0.414, _N, NO_DIFFERENCE),
        YcbSpec("cracker_box", "003", (0.072, 0.164, 0.214), 0.411, _N, NO_DIFFERENCE),
        YcbSpec("sugar_box", "004", (0.038, 0.089, 0.175), 0.514, _N, NO_DIFFERENCE),
        YcbSpec("tomato_soup_can", "005", (0.067, 0.068, 0.102), 0.349, _N, NO_DIFFERENCE),
        YcbSpec("mustard_bottle", "006", (0.058, 0.096, 0.192), 0.603, _N, NO_DIFFERENCE),
        YcbSpec("tuna_fish_can", "007", (0.085, 0.085, 0.033), 0.171, _N, METAL_REFLECTIONS),
        YcbSpec("pudding_box", "008", (0.035, 0.089, 0.110), 0.187, _N, PRODUCT_UPDATE,
                "listed 35 × 110 × 89 mm; stands on its short side here (longest side vertical)"),
        YcbSpec("gelatin_box", "009", (0.030, 0.073, 0.090), 0.097, _N, NO_DIFFERENCE),
        YcbSpec("potted_meat_can", "010", (0.057, 0.083, 0.102), 0.370, _N, METAL_REFLECTIONS),
        YcbSpec("banana", "011", (0.069, 0.198, 0.036), 0.066, _N, NO_DIFFERENCE, "lies flat, length along y"),
        YcbSpec("pitcher_base", "019", (0.166, 0.108, 0.235), 0.178, _N, TEXTURELESS,
                "listed 108 × 235 mm is the body; x adds the handle and spout (estimated)"),
        YcbSpec("bleach_cleanser", "021", (0.098, 0.065, 0.250), 1.131, _N, NO_DIFFERENCE),
        YcbSpec("bowl", "024", (0.159, 0.159, 0.053), 0.147, _A, NO_DIFFERENCE),
        YcbSpec("mug", "025", (0.117, 0.080, 0.082), 0.118, _N, NO_DIFFERENCE,
                "listed 80 × 82 mm is the body; x adds the handle (estimated)"),
        YcbSpec("power_drill", "035", (0.057, 0.184, 0.187), 0.895, _N, PRODUCT_UPDATE,
                "stands on its battery, chuck towards −y"),
        YcbSpec("wood_block", "036", (0.085, 0.085, 0.200), 0.729, _D, TEXTURELESS),
        YcbSpec("scissors", "037", (0.088, 0.198, 0.015), 0.082, _N, METAL_REFLECTIONS, "lies flat, tips towards +y"),
        YcbSpec("large_marker", "040", (0.018, 0.121, 0.018), 0.016, _N, SMALL_IN_IMAGE,
                "lies flat, cap towards +y; no clip"),
        YcbSpec("extra_large_clamp", "052", (0.165, 0.213, 0.037), 0.202, _D, TEXTURELESS,
                "lies flat, jaws towards +y; ADD-S by the YCB-Video convention"),
        YcbSpec("foam_brick", "061", (0.051, 0.052, 0.078), 0.028, _D, TEXTURELESS),
    )
}
assert tuple(_SPECS) == YCB_NAMES


class UnknownObjectError(KeyError):
    """Asked for an object that is not one of the 20 built-in YCB proxies."""

    def __str__(self) -> str:  # KeyError would print the repr of its argument
        return str(self.args[0]) if self.args else "unknown object"


def ycb_spec(name: str) -> YcbSpec:
    """The spec of a built-in object by its short name (``"mug"``) or YCB folder name (``"025_mug"``)."""
    short = name.split("_", 1)[1] if name[:3].isdigit() and "_" in name else name
    if short not in _SPECS:
        raise UnknownObjectError(f"unknown YCB object {name!r}; known: {', '.join(YCB_NAMES)}")
    return _SPECS[short]


# ---------------------------------------------------------------------------------------------
# Materials
# ---------------------------------------------------------------------------------------------


@dataclass(frozen=True)
class _Look:
    """Geometry plus the two textures of one object, before finishing."""

    mesh: UVMesh
    catalog: np.ndarray
    physical: np.ndarray | None = None  # None: same as catalog
    specular: float = 0.15
    shininess: float = 16.0


def _materials(spec: YcbSpec, look: _Look) -> tuple[Material, Material]:
    catalog = Material(texture=look.catalog, specular=look.specular, shininess=look.shininess)
    phys_tex = look.catalog if look.physical is None else look.physical
    if spec.world_difference == METAL_REFLECTIONS:
        physical = Material(texture=phys_tex, specular=0.9, shininess=80.0, metallic=True)
    else:
        physical = Material(texture=phys_tex, specular=look.specular, shininess=look.shininess)
    return catalog, physical


# ---------------------------------------------------------------------------------------------
# Shape helpers
# ---------------------------------------------------------------------------------------------


def _can_profile(R: float, H: float, rim: float = 0.0025, recess: float = 0.003, bead: float = 0.001) -> np.ndarray:
    """(N, 2) profile of a food can of radius R and height H (metres): rolled rims, recessed ends."""
    pts = [
        (0.0, recess),
        (R - 2 * rim, recess),
        (R - rim, 0.0),
        (R - bead, 0.0),
        (R, 1.5 * rim),
        (R, H - 1.5 * rim),
        (R - bead, H),
        (R - rim, H),
        (R - 2 * rim, H - recess),
        (0.0, H - recess),
    ]
    radii = [0, 0.001, 0.0008, 0.0008, 0.001, 0.001, 0.0008, 0.0008, 0.001, 0]
    return S.rounded_profile(pts, radii, arc_segments=3)


def _chart(profile: np.ndarray, region: UVRect = UNIT_RECT, aspect: float = 1.0, squareness: float = 2.0) -> UVRect:
    """The part of ``region`` a revolve chart of ``profile`` fills with square texels (largest section)."""
    width = float(profile[:, 0].max()) * S.section_perimeter(aspect, squareness)
    return S.iso_rect(region, width, S.profile_length(profile))


def _side_band(profile: np.ndarray, v: np.ndarray, r_min: float) -> tuple[float, float]:
    return S.profile_band(profile, v, profile[:, 0] >= r_min)


def _planar_rect(box: tuple[float, float, float, float], bounds: np.ndarray) -> UVRect:
    """Where the xy rectangle ``box`` falls in a planar projection over ``bounds`` (same units)."""
    x0, y0, x1, y1 = bounds
    return UVRect((box[0] - x0) / (x1 - x0), (box[1] - y0) / (y1 - y0), (box[2] - x0) / (x1 - x0),
                  (box[3] - y0) / (y1 - y0))


def _box_object(spec: YcbSpec, radius: float, paint: Callable[[dict[str, UVRect], int], np.ndarray],
                tex_size: int) -> tuple[UVMesh, np.ndarray]:
    layout = S.box_uv_layout(spec.size)
    return S.box(spec.size, radius=radius, layout=layout), paint(layout, tex_size)


# ---------------------------------------------------------------------------------------------
# The 20 builders
# ---------------------------------------------------------------------------------------------


def _master_chef_can(spec: YcbSpec) -> _Look:
    R, H = spec.size[0] / 2, spec.size[2]
    prof = _can_profile(R, H, rim=0.003, recess=0.004)
    v = S.profile_arclength(prof)
    chart = _chart(prof)
    mesh = S.revolve(prof, 96, v).in_rect(chart)
    tex = T.master_chef_can(chart, _side_band(prof, v, R - 1e-9), 1024, spec.name)
    return _Look(mesh, tex, specular=0.35, shininess=32)


def _tomato_soup_can(spec: YcbSpec) -> _Look:
    R, H = (spec.size[0] + spec.size[1]) / 4, spec.size[2]
    prof = _can_profile(R, H)
    v = S.profile_arclength(prof)
    chart = _chart(prof)
    mesh = S.revolve(prof, 80, v).in_rect(chart)
    tex = T.tomato_soup_can(chart, _side_band(prof, v, R - 1e-9), 512, spec.name)
    return _Look(mesh, tex, specular=0.35, shininess=32)


def _tuna_fish_can(spec: YcbSpec) -> _Look:
    R, H = spec.size[0] / 2, spec.size[2]
    prof = _can_profile(R, H, rim=0.0025, recess=0.002)
    v = S.profile_arclength(prof)
    chart = _chart(prof)
    mesh = S.revolve(prof, 96, v).in_rect(chart)
    tex = T.tuna_fish_can(chart, _side_band(prof, v, R - 1e-9), 512, spec.name)
    return _Look(mesh, tex, specular=0.2, shininess=20)


def _potted_meat_can(spec: YcbSpec) -> _Look:
    # A rectangular can with rounded corners: a superellipse cross-section, a flanged key-open lid.
    R, H = spec.size[0] / 2, spec.size[2]
    aspect = spec.size[1] / spec.size[0]
    lid = 0.006
    pts = [
        (0.0, 0.003), (R - 0.004, 0.003), (R - 0.002, 0.0), (R - 0.0005, 0.0), (R - 0.0005, 0.004),
        (R - 0.0015, 0.006), (R - 0.0015, H - lid - 0.004), (R, H - lid), (R, H - lid + 0.002),
        (R - 0.003, H - lid + 0.003), (R - 0.004, H), (0.0, H),
    ]
    radii = [0, 0.001, 0.001, 0.0005, 0.001, 0.001, 0.001, 0.0007, 0.0007, 0.001, 0.002, 0]
    prof = S.rounded_profile(pts, radii, 3)
    v = S.profile_arclength(prof)
    chart = _chart(prof, aspect=aspect, squareness=4.5)
    mesh = S.revolve(prof, 96, v, aspect=aspect, squareness=4.5).in_rect(chart)
    body = (prof[:, 0] >= R - 0.0016) & (prof[:, 1] > 0.005) & (prof[:, 1] < H - lid - 0.003)
    tex = T.potted_meat_can(chart, S.profile_band(prof, v, body), 512, spec.name)
    return _Look(mesh, tex, specular=0.2, shininess=20)


def _cracker_box(spec: YcbSpec) -> _Look:
    mesh, tex = _box_object(spec, 0.002, lambda lay, n: T.cracker_box(lay, n, spec.name), 1024)
    return _Look(mesh, tex, specular=0.08, shininess=8)


def _sugar_box(spec: YcbSpec) -> _Look:
    mesh, tex = _box_object(spec, 0.0015, lambda lay, n: T.sugar_box(lay, n, spec.name), 1024)
    return _Look(mesh, tex, specular=0.08, shininess=8)


def _pudding_box(spec: YcbSpec) -> _Look:
    layout = S.box_uv_layout(spec.size)
    mesh = S.box(spec.size, radius=0.0015, layout=layout)
    old = T.pudding_box(layout, 512, spec.name, redesigned=False)
    new = T.pudding_box(layout, 512, spec.name, redesigned=True)
    return _Look(mesh, old, new, specular=0.08, shininess=8)


def _gelatin_box(spec: YcbSpec) -> _Look:
    mesh, tex = _box_object(spec, 0.0015, lambda lay, n: T.gelatin_box(lay, n, spec.name), 512)
    return _Look(mesh, tex, specular=0.08, shininess=8)


def _mustard_bottle(spec: YcbSpec) -> _Look:
    R = spec.size[0] / 2  # x half-width; y is R · aspect
    flat = spec.size[1] / spec.size[0]
    side = S.smooth_path([(R - 0.0006, 0.007), (R, 0.03), (R, 0.065), (0.0279, 0.1), (0.0252, 0.126), (0.0175, 0.146),
                          (0.0119, 0.1535)], 30)
    pts = [(0.0, 0.0), (0.025, 0.0), *map(tuple, side), (0.0115, 0.162), (0.0, 0.162)]
    radii = [0.0] * len(pts)
    radii[1], radii[-3], radii[-2] = 0.004, 0.001, 0.001
    prof = S.rounded_profile(pts, radii, 4)
    v = S.profile_arclength(prof)
    z = prof[:, 1]
    aspect = np.interp(z, [0.0, 0.112, 0.134, 0.149, 0.155], [flat, flat, 0.9 * flat, 0.55 * flat + 0.45, 1.0])
    body_rect = _chart(prof, UVRect(0.0, 0.0, 0.8, 1.0), aspect=flat)
    cap_rect, nozzle_rect = UVRect(0.82, 0.55, 1.0, 1.0), UVRect(0.82, 0.0, 1.0, 0.5)
    body = S.revolve(prof, 96, v, aspect=aspect).in_rect(body_rect)
    cap_prof = S.rounded_profile([(0, 0.153), (0.0145, 0.153), (0.0145, 0.172), (0.009, 0.177), (0, 0.177)],
                                 [0, 0.001, 0.003, 0.003, 0], 3)
    cap = S.revolve(cap_prof, 48).in_rect(cap_rect)
    noz_prof = S.rounded_profile([(0, 0.0), (0.0065, 0.0), (0.0065, 0.004), (0.0025, 0.019), (0, 0.0195)],
                                 [0, 0.0005, 0.001, 0.001, 0], 2)
    nozzle = (
        S.revolve(noz_prof, 24)
        .transformed(S.translation([0, 0.004, 0.1735]) @ S.rotation("x", np.radians(-22)))
        .in_rect(nozzle_rect)
    )
    mesh = S.union([body, cap, nozzle])
    band = (S.profile_v_at_height(prof, v, 0.018), S.profile_v_at_height(prof, v, 0.105))
    tex = T.mustard_bottle(body_rect, band, cap_rect, nozzle_rect, 1024, spec.name)
    return _Look(mesh, tex, specular=0.3, shininess=24)


def _bleach_cleanser(spec: YcbSpec) -> _Look:
    R = spec.size[0] / 2
    flat = spec.size[1] / spec.size[0]
    pts = [(0.0, 0.0), (0.045, 0.0), (R, 0.012), (R, 0.125), (0.041, 0.152), (0.040, 0.166), (0.044, 0.186),
           (0.040, 0.202), (0.026, 0.219), (0.0135, 0.226), (0.0135, 0.233), (0.0, 0.233)]
    prof = S.rounded_profile(pts, [0, 0.006, 0.01, 0.02, 0.015, 0.01, 0.01, 0.01, 0.006, 0.002, 0.001, 0], 5)
    v = S.profile_arclength(prof)
    z = prof[:, 1]
    aspect = np.interp(z, [0.0, 0.2, 0.219, 0.226], [flat, flat, 0.75, 1.0])
    square = np.interp(z, [0.0, 0.2, 0.219, 0.226], [3.2, 3.2, 2.5, 2.0])
    body_rect = _chart(prof, UVRect(0.0, 0.0, 0.84, 1.0), aspect=flat, squareness=3.2)
    cap_rect = UVRect(0.86, 0.0, 1.0, 1.0)
    body = S.revolve(prof, 96, v, aspect=aspect, squareness=square).in_rect(body_rect)
    cap_prof = S.rounded_profile([(0, 0.229), (0.0175, 0.229), (0.0175, 0.243), (0.006, 0.250), (0, 0.250)],
                                 [0, 0.001, 0.003, 0.002, 0], 3)
    cap = S.revolve(cap_prof, 48).in_rect(cap_rect)
    mesh = S.union([body, cap])
    band = (S.profile_v_at_height(prof, v, 0.02), S.profile_v_at_height(prof, v, 0.135))
    tex = T.bleach_cleanser(body_rect, band, cap_rect, 1024, spec.name)
    return _Look(mesh, tex, specular=0.25, shininess=24)


def _bowl(spec: YcbSpec) -> _Look:
    R, H, t, Rf = spec.size[0] / 2, spec.size[2], 0.003, 0.034
    phi = np.linspace(0.0, np.pi / 2, 28)
    top = H - t / 2
    outer = np.stack([Rf + (R - Rf) * np.sin(phi), top * (1 - np.cos(phi))], 1)
    tangent = np.stack([(R - Rf) * np.cos(phi), top * np.sin(phi)], 1)
    normal = np.stack([tangent[:, 1], -tangent[:, 0]], 1)
    normal /= np.linalg.norm(normal, axis=1, keepdims=True)
    inner = outer - t * normal
    rim_a = np.linspace(0.0, np.pi, 7)[1:-1]
    rim = np.stack([R - t / 2 + (t / 2) * np.cos(rim_a), top + (t / 2) * np.sin(rim_a)], 1)
    prof = np.concatenate([[[0.0, 0.0]], outer, rim, inner[::-1], [[0.0, t]]])
    mesh = S.revolve(prof, 96)
    tex = T.plain_with_shading((190, 24, 30), 512, spec.name, 0.04, vertical_only=True)
    return _Look(mesh, tex, specular=0.3, shininess=32)


def _mug(spec: YcbSpec) -> _Look:
    R, H = spec.size[1] / 2, spec.size[2]
    outer_rect, inner_rect, handle_rect = UVRect(0, 0.4, 1, 1), UVRect(0, 0.12, 1, 0.38), UVRect(0, 0, 1, 0.1)
    outer = S.revolve(
        S.rounded_profile([(0, 0), (R - 0.003, 0), (R, 0.006), (R, H), (0, H)], [0, 0.002, 0.004, 0.0015, 0], 4), 80
    ).in_rect(outer_rect)
    cavity = S.revolve(
        S.rounded_profile([(0, 0.006), (R - 0.004, 0.006), (R - 0.004, H + 0.02), (0, H + 0.02)],
                          [0, 0.006, 0, 0], 5), 80
    ).in_rect(inner_rect)
    x_out = spec.size[0] - R  # handle's outermost x
    ctrl = np.array([[R - 0.006, 0.066], [R + 0.012, 0.068], [x_out - 0.009, 0.061], [x_out - 0.0045, 0.042],
                     [x_out - 0.008, 0.024], [R + 0.010, 0.016], [R - 0.006, 0.018]])
    path2 = S.smooth_path(ctrl, 40)
    path = np.column_stack([path2[:, 0], np.zeros(len(path2)), path2[:, 1]])
    handle = S.tube(path, 0.0065, 20, aspect=0.68, normal=[0, 1, 0]).in_rect(handle_rect)
    mesh = S.difference(S.union([outer, handle]), [cavity])
    tex = T.mug(512, spec.name)
    return _Look(mesh, tex, specular=0.5, shininess=48)


def _pitcher_base(spec: YcbSpec) -> _Look:
    H = spec.size[2]
    R = spec.size[1] / 2
    wall = 0.0028
    outer_pts = [(0, 0), (0.046, 0), (0.052, 0.03), (R, 0.075), (0.050, 0.13), (0.0465, 0.18), (0.048, 0.215),
                 (0.052, H), (0, H)]
    radii = [0, 0.006, 0.03, 0.05, 0.05, 0.03, 0.03, 0.002, 0]
    outer_prof = S.rounded_profile(outer_pts, radii, 5)
    in_pts = [(0, 0.003)] + [(r - wall, max(z, 0.003)) for r, z in outer_pts[1:-1]] + [(0, H + 0.03)]
    in_pts[-2] = (0.052 - wall, H + 0.03)
    inner_prof = S.rounded_profile(in_pts, [0, 0.006, 0.03, 0.05, 0.05, 0.03, 0.03, 0.0, 0], 5)

    def spout(V: np.ndarray) -> np.ndarray:
        # Pull the rim out into a lip towards +x; the same map for outside and cavity keeps the wall even.
        r = np.hypot(V[:, 0], V[:, 1])
        th = np.arctan2(V[:, 1], V[:, 0])
        wz = np.clip((V[:, 2] - 0.17) / (H - 0.17), 0.0, None) ** 2
        wt = np.maximum(np.cos(th), 0.0) ** 10
        grow = 1.0 + 0.3 * wz * wt * (r > 1e-9)
        V[:, 0] *= grow
        V[:, 1] *= grow
        return V

    body_rect, cav_rect, handle_rect = UVRect(0, 0.4, 1, 1), UVRect(0, 0.17, 1, 0.38), UVRect(0, 0, 1, 0.15)
    outer = S.revolve(outer_prof, 96).warped(spout).in_rect(body_rect)
    cavity = S.revolve(inner_prof, 96).warped(spout).in_rect(cav_rect)
    x_back = -0.100  # the handle's outermost centre-line x
    ctrl = np.array([[-0.040, 0.212], [-0.07, 0.214], [x_back + 0.014, 0.198], [x_back + 0.007, 0.15],
                     [x_back + 0.016, 0.1], [-0.066, 0.072], [-0.042, 0.062]])
    path2 = S.smooth_path(ctrl, 48)
    path = np.column_stack([path2[:, 0], np.zeros(len(path2)), path2[:, 1]])
    handle = S.tube(path, 0.012, 20, aspect=0.55, normal=[0, 1, 0]).in_rect(handle_rect)
    mesh = S.difference(S.union([outer, handle]), [cavity])
    rng = T.rng_for(spec.name, "scan")
    blue = (70, 120, 190)
    return _Look(mesh, T.scan_texture(blue, 1024, rng), T.uniform_texture(T.shift_color(blue, 0, 0.95, 1.06)),
                 specular=0.3, shininess=30)


def _power_drill(spec: YcbSpec) -> _Look:
    L, Zh = spec.size[1], spec.size[2] / 2
    Rh = spec.size[0] / 2
    zc = Zh - Rh  # motor axis height
    regions = {"housing": UVRect(0, 0.42, 0.6, 1), "chuck": UVRect(0.62, 0.72, 1, 1), "grip": UVRect(0.62, 0.42, 1, 0.7),
               "trigger": UVRect(0.75, 0.0, 1.0, 0.2)}
    # Motor housing and chuck: revolved about their own z, then turned so that axis runs along −y.
    to_axis = S.translation([0, 0, zc]) @ S.rotation("x", np.pi / 2) @ S.rotation("z", np.pi / 2)
    housing_prof = S.rounded_profile(
        [(0, 0), (0.017, 0), (Rh - 0.002, 0.012), (Rh, 0.045), (Rh, 0.095), (0.024, 0.122), (0.021, 0.142),
         (0, 0.142)], [0, 0.004, 0.012, 0.02, 0.02, 0.01, 0.002, 0], 5)
    regions["housing"] = _chart(housing_prof, regions["housing"])
    housing = S.revolve(housing_prof, 64).transformed(to_axis).in_rect(regions["housing"])
    chuck_prof = S.rounded_profile(
        [(0, 0.136), (0.0195, 0.136), (0.0195, 0.166), (0.014, 0.178), (0.006, 0.179), (0.006, L), (0, L)],
        [0, 0.001, 0.002, 0.003, 0.001, 0.0005, 0], 3)
    regions["chuck"] = _chart(chuck_prof, regions["chuck"])
    chuck = S.revolve(chuck_prof, 48).transformed(to_axis).in_rect(regions["chuck"])
    grip_path = np.column_stack([np.zeros(12), np.linspace(-0.052, -0.036, 12), np.linspace(zc + 0.005, -Zh + 0.04, 12)])
    grip = S.tube(grip_path, 0.0165, 24, aspect=1.3, normal=[1, 0, 0]).in_rect(regions["grip"])
    bat_size = (spec.size[0] - 0.002, 0.112, 0.05)
    bat_rect = UVRect(0, 0, 0.73, 0.4)
    bat_layout = {k: bat_rect.sub(r) for k, r in S.box_uv_layout(bat_size, aspect=0.73 / 0.4).items()}
    battery = S.box(bat_size, 0.006, bat_layout).translated([0, -0.058, -Zh + bat_size[2] / 2])
    regions.update({f"battery:{k}": r for k, r in bat_layout.items()})
    trig_layout = {k: regions["trigger"].sub(r) for k, r in S.box_uv_layout((0.012, 0.014, 0.026), aspect=1.25).items()}
    trigger = S.box((0.012, 0.014, 0.026), 0.003, trig_layout).translated([0, -0.078, zc - 0.036])
    mesh = S.union([housing, chuck, grip, battery, trigger])
    old = T.power_drill(regions, 1024, spec.name, redesigned=False)
    new = T.power_drill(regions, 1024, spec.name, redesigned=True)
    return _Look(mesh, old, new, specular=0.25, shininess=24)


def _banana(spec: YcbSpec) -> _Look:
    r_max = spec.size[2] / 2
    chord, sag = 0.172, spec.size[0] - 2 * r_max - 0.001
    Rc = (chord**2 / 4 + sag**2) / (2 * sag)
    a0 = np.arcsin(chord / 2 / Rc)
    t = np.linspace(0.0, 1.0, 44)
    a = -a0 + 2 * a0 * t
    arc = np.column_stack([Rc * (1 - np.cos(a)) - sag / 2, Rc * np.sin(a), np.zeros_like(a)])
    radius = r_max * np.maximum(np.sin(np.pi * np.clip(t * 1.04 - 0.02, 0, 1)) ** 0.55, 0.22)
    # The stem: a thin straight piece continuing the curve's end tangent.
    end_dir = arc[-1] - arc[-2]
    end_dir /= np.linalg.norm(end_dir)
    stem = arc[-1] + np.outer(np.linspace(0.004, 0.02, 5), end_dir)
    path = np.concatenate([arc, stem])
    radius = np.concatenate([radius, np.full(len(stem), 0.0038)])
    mesh = S.tube(path, radius, 20, aspect=1.0, normal=[0, 0, 1], round_caps=3)
    return _Look(mesh, T.banana(UNIT_RECT, 512, spec.name), specular=0.15, shininess=12)


def _large_marker(spec: YcbSpec) -> _Look:
    L, R = spec.size[1], spec.size[0] / 2
    pts = [(0, 0), (R - 0.0025, 0), (R - 0.001, 0.004), (R - 0.001, 0.082), (R, 0.0825), (R, 0.116),
           (R - 0.0025, L), (0, L)]
    prof = S.rounded_profile(pts, [0, 0.001, 0.0008, 0.0003, 0.0003, 0.003, 0.001, 0], 3)
    v = S.profile_arclength(prof)
    chart = _chart(prof)
    mesh = S.revolve(prof, 40, v).in_rect(chart).transformed(S.rotation("x", -np.pi / 2))
    barrel = S.profile_band(prof, v, (prof[:, 0] >= R - 0.0011) & (prof[:, 1] < 0.0821))
    cap = S.profile_band(prof, v, (prof[:, 0] >= R - 1e-9))
    tex = T.large_marker(chart, barrel, cap, 512, spec.name)
    return _Look(mesh, tex, specular=0.3, shininess=30)


def _scissors(spec: YcbSpec) -> _Look:
    from shapely import affinity
    from shapely.geometry import Point, Polygon

    mm = 0.001
    pivot = (0.0, 20.0)

    def ring(cx, cy, ax, ay, hx, hy):
        outer = affinity.scale(Point(cx, cy).buffer(1.0, 32), ax, ay)
        return outer.difference(affinity.scale(Point(cx, cy).buffer(1.0, 32), hx, hy))

    loop_l = ring(-21.0, -62.0, 24.5, 36.0, 15.5, 27.0)
    loop_r = ring(21.0, -56.0, 21.5, 30.0, 13.5, 21.0)
    shank_l = Polygon([(-6, 26), (7, 22), (-12, -28), (-27, -27)]).union(Point(0, 20).buffer(9, 16))
    shank_r = Polygon([(6, 26), (-7, 22), (12, -30), (27, -28)])
    blade_a = Polygon([(-10.5, 12), (9.5, 16), (4.5, 99), (-2.5, 96.5)])
    blade_b = Polygon([(10.5, 12), (-9.5, 16), (-3.5, 98.5), (2.5, 96)])
    handle_l = loop_l.union(shank_l)
    handle_r = loop_r.union(shank_r)
    geoms = [handle_l, handle_r, blade_a, blade_b]
    bounds_mm = np.array([min(g.bounds[0] for g in geoms), min(g.bounds[1] for g in geoms),
                          max(g.bounds[2] for g in geoms), max(g.bounds[3] for g in geoms)])
    b = bounds_mm * mm

    def slab(poly, z0, z1):
        return S.extrude(affinity.scale(poly, mm, mm, origin=(0, 0)), (z1 - z0) * mm, (z0 + z1) / 2 * mm, b)

    parts = [
        slab(handle_l, -7.5, 0.6),
        slab(handle_r, -0.6, 7.5),
        slab(blade_a, -1.4, 1.2),
        slab(blade_b, -1.2, 1.4),
        S.cylinder(0.0045, 0.0095, 24).translated([pivot[0] * mm, pivot[1] * mm, 0.0]).in_rect(_planar_rect(
            (pivot[0] - 4.5, pivot[1] - 4.5, pivot[0] + 4.5, pivot[1] + 4.5), bounds_mm)),
    ]
    mesh = S.union(parts)
    tex = T.scissors([blade_a, blade_b, Point(*pivot).buffer(4.5)], [handle_l, handle_r], bounds_mm, 512, spec.name)
    return _Look(mesh, tex, specular=0.2, shininess=24)


def _extra_large_clamp(spec: YcbSpec) -> _Look:
    from shapely import affinity
    from shapely.geometry import LineString, Point
    from shapely.geometry import box as sbox
    from shapely.ops import unary_union

    mm = 0.001
    X, Y, Z = (s / mm for s in spec.size)
    hx, hy = X / 2, Y / 2

    def lever(sign: float):
        jaw = LineString([(sign * 5, hy - 12), (sign * 9, 62), (sign * 14, 30)]).buffer(6.5, 12)
        handle = LineString([(sign * 14, 30), (sign * 40, -28), (sign * (hx - 12), -(hy - 12))]).buffer(11.0, 12)
        return unary_union([jaw, handle])

    levers = unary_union([lever(+1), lever(-1)])
    hub = Point(0, 30).buffer(20, 24)
    pads = unary_union([sbox(0.4, hy - 18, 13, hy).buffer(1.5, 6), sbox(-13, hy - 18, -0.4, hy).buffer(1.5, 6)])
    pads = affinity.translate(pads, 0, -1.5)
    bounds = (-hx, -hy, hx, hy)
    b = tuple(v * mm for v in bounds)

    def slab(poly, thick):
        return S.extrude(affinity.scale(poly, mm, mm, origin=(0, 0)), thick * mm, 0.0, b)

    mesh = S.union([slab(levers, 24), slab(hub, Z), slab(pads, Z - 4)])
    rng = T.rng_for(spec.name, "scan")
    dark = (52, 54, 60)
    return _Look(mesh, T.scan_texture(dark, 1024, rng, hue_deg=8), T.uniform_texture(T.shift_color(dark, 0, 1, 0.9)),
                 specular=0.2, shininess=16)


def _wood_block(spec: YcbSpec) -> _Look:
    wood = (206, 166, 112)
    rng = T.rng_for(spec.name, "scan")
    mesh = S.box(spec.size, radius=0.0015)
    return _Look(mesh, T.scan_texture(wood, 1024, rng), T.uniform_texture(T.shift_color(wood, -3, 0.9, 0.96)),
                 specular=0.05, shininess=6)


def _foam_brick(spec: YcbSpec) -> _Look:
    red = (205, 62, 52)
    rng = T.rng_for(spec.name, "scan")
    mesh = S.box(spec.size, radius=0.004)
    return _Look(mesh, T.scan_texture(red, 512, rng), T.uniform_texture(T.shift_color(red, 3, 0.95, 1.05)),
                 specular=0.03, shininess=4)


_BUILDERS: dict[str, Callable[[YcbSpec], _Look]] = {
    "master_chef_can": _master_chef_can,
    "cracker_box": _cracker_box,
    "sugar_box": _sugar_box,
    "tomato_soup_can": _tomato_soup_can,
    "mustard_bottle": _mustard_bottle,
    "tuna_fish_can": _tuna_fish_can,
    "pudding_box": _pudding_box,
    "gelatin_box": _gelatin_box,
    "potted_meat_can": _potted_meat_can,
    "banana": _banana,
    "pitcher_base": _pitcher_base,
    "bleach_cleanser": _bleach_cleanser,
    "bowl": _bowl,
    "mug": _mug,
    "power_drill": _power_drill,
    "wood_block": _wood_block,
    "scissors": _scissors,
    "large_marker": _large_marker,
    "extra_large_clamp": _extra_large_clamp,
    "foam_brick": _foam_brick,
}
assert tuple(_BUILDERS) == YCB_NAMES


def build_ycb_object(name: str) -> ObjectModel:
    """Build the procedural proxy of a YCB object (short or folder name); deterministic.

    Raises :class:`UnknownObjectError` (a ``KeyError``) for names that are not among
    :data:`YCB_NAMES`, and :class:`~selfpose.objects.shapes.MeshBuildError` if a
    shape fails its closedness check (a bug in the generator, never expected).
    """
    spec = ycb_spec(name)
    look = _BUILDERS[spec.name](spec)
    mesh, _ = S.fit_to_size(look.mesh, spec.size)
    mesh, normals = S.crease_normals(mesh)
    # Check in float32, the precision the model stores, so that merging by position still closes it.
    mesh = UVMesh(mesh.vertices.astype(np.float32).astype(np.float64), mesh.faces, mesh.uv)
    if not S.is_closed_manifold(mesh) or S.signed_volume(mesh) <= 0:
        raise S.MeshBuildError(f"{spec.name}: generated mesh is not a closed, outward-facing manifold")
    catalog, physical = _materials(spec, look)
    notes = [f"YCB {spec.full_name}, procedural proxy ({GENERATOR_VERSION})"]
    if spec.note:
        notes.append(spec.note)
    if spec.world_difference != NO_DIFFERENCE:
        notes.append(f"world differs: {spec.world_difference}")
    return ObjectModel(
        name=spec.name,
        vertices=mesh.vertices,
        faces=mesh.faces,
        normals=normals,
        uv=mesh.uv,
        catalog=catalog,
        physical=physical,
        symmetry=spec.symmetry,
        mass=spec.mass,
        size=np.array(spec.size),
        source=f"procedural:ycb-{spec.ycb_id}",
        notes=tuple(notes),
    )
