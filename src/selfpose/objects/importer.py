"""Import real object models into the catalog: OBJ, PLY, GLB, YCB ``google_16k`` and BOP ``models/``.

What is accepted:

- a mesh file (``.obj`` with its ``.mtl`` and texture, ``.ply`` with a texture or
  vertex colours, ``.glb``/``.gltf``), in metres unless ``scale`` says otherwise;
- a YCB object folder (``002_master_chef_can/``) or its ``google_16k/`` folder
  (``textured.obj`` + ``texture_map.png``, metres);
- a BOP ``models/`` folder (``models_info.json``, ``obj_000001.ply``…, millimetres)
  with ``obj_id``, or one ``obj_XXXXXX.ply`` inside such a folder. The symmetries
  recorded in ``models_info.json`` set the symmetry class.

Every problem that makes the model unusable raises :class:`ImportProblem` with a
one-line message before anything is written to the catalog. Problems that only
make later steps approximate (a mesh that is not watertight) are returned as
warnings and kept in the model's ``notes``.
"""

from __future__ import annotations

import json
import re
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from selfpose.objects.model import Material, ObjectModel, Symmetry

MESH_SUFFIXES = (".obj", ".ply", ".glb", ".gltf", ".off", ".stl")
# A tabletop object spans roughly 1 cm to 1 m; outside [MIN, MAX] the units are plainly wrong.
MIN_EXTENT_M = 0.005
MAX_EXTENT_M = 1.5
DEFAULT_DENSITY = 600.0  # kg/m³, for a mass estimate when none is given (household objects: 200–1200)
NAME_PATTERN = re.compile(r"^[a-z0-9][a-z0-9_\-]{0,63}$")


class ImportProblem(Exception):
    """The input cannot become a catalog object; the message says why in one line."""


@dataclass
class ImportResult:
    model: ObjectModel
    warnings: list[str] = field(default_factory=list)


@dataclass(frozen=True)
class _Source:
    mesh_path: Path
    scale: float  # multiply file units by this to get metres
    symmetry: Symmetry | None
    kind: str


def _resolve_source(path: Path, obj_id: int | None) -> _Source:
    if not path.exists():
        raise ImportProblem(f"no such file or folder: {path}")
    if path.is_dir():
        if (path / "models_info.json").is_file():
            return _bop_source(path, obj_id)
        for candidate in (path / "google_16k" / "textured.obj", path / "textured.obj"):
            if candidate.is_file():
                return _Source(candidate, 1.0, None, "ycb-google_16k")
        meshes = sorted(p for p in path.iterdir() if p.suffix.lower() in MESH_SUFFIXES)
        if len(meshes) == 1:
            return _Source(meshes[0], 1.0, None, "mesh")
        hint = f" ({len(meshes)} meshes found: name one)" if meshes else ""
        raise ImportProblem(
            f"{path} is neither a YCB object folder (google_16k/textured.obj), a BOP models/ folder "
            f"(models_info.json) nor a folder with one mesh{hint}"
        )
    if path.suffix.lower() not in MESH_SUFFIXES:
        raise ImportProblem(f"{path.name}: unsupported file type {path.suffix!r}; use one of {', '.join(MESH_SUFFIXES)}")
    if (path.parent / "models_info.json").is_file() and re.fullmatch(r"obj_\d+", path.stem):
        return _bop_source(path.parent, int(path.stem[4:]))
    return _Source(path, 1.0, None, "mesh")


def _bop_source(models_dir: Path, obj_id: int | None) -> _Source:
    try:
        info = json.loads((models_dir / "models_info.json").read_text())
    except (OSError, ValueError) as e:
        raise ImportProblem(f"{models_dir / 'models_info.json'} is not readable JSON ({e})") from e
    ids = sorted(int(k) for k in info)
    if obj_id is None:
        if len(ids) != 1:
            raise ImportProblem(f"{models_dir} holds {len(ids)} BOP objects ({ids[:8]}…); choose one with --obj-id")
        obj_id = ids[0]
    if str(obj_id) not in info:
        raise ImportProblem(f"object id {obj_id} is not in {models_dir / 'models_info.json'} (ids: {ids[:8]})")
    mesh = models_dir / f"obj_{obj_id:06d}.ply"
    if not mesh.is_file():
        raise ImportProblem(f"BOP model file not found: {mesh}")
    entry = info[str(obj_id)]
    if entry.get("symmetries_continuous"):
        symmetry = Symmetry.AXIAL
    elif entry.get("symmetries_discrete"):
        symmetry = Symmetry.DISCRETE
    else:
        symmetry = Symmetry.NONE
    return _Source(mesh, 0.001, symmetry, "bop")  # BOP models are in millimetres


def _missing_textures(mesh_path: Path, untextured: bool = False) -> list[str]:
    """The material and texture files a mesh file names that do not exist (trimesh would skip them silently), one line each.

    A texture that exists but does not decode raises ImportProblem (a damaged file is
    not an absent one), unless ``untextured``: then no texture is read at all.
    """
    from PIL import Image

    referenced: list[Path] = []
    missing: list[str] = []
    suffix = mesh_path.suffix.lower()
    if suffix == ".obj":
        for line in mesh_path.read_text(errors="replace").splitlines():
            if line.startswith("mtllib"):
                mtl = mesh_path.parent / line.split(maxsplit=1)[1].strip()
                if not mtl.is_file():
                    missing.append(f"material file {mtl.name}")
                    continue
                for mline in mtl.read_text(errors="replace").splitlines():
                    parts = mline.strip().split()
                    if parts and parts[0].lower() in ("map_kd", "map_ka") and len(parts) > 1:
                        referenced.append(mtl.parent / parts[-1])
    elif suffix == ".ply":
        with open(mesh_path, "rb") as f:
            head = f.read(4096).split(b"end_header")[0].decode("ascii", errors="replace")
        for line in head.splitlines():
            parts = line.split()
            if len(parts) >= 3 and parts[0] == "comment" and parts[1] == "TextureFile":
                referenced.append(mesh_path.parent / parts[2])
    for tex in referenced:
        if not tex.is_file():
            missing.append(f"texture {tex.name}")
            continue
        if untextured:
            continue
        try:
            with Image.open(tex) as im:
                im.load()
        except Exception as e:  # PIL raises many types for bad images
            raise ImportProblem(f"texture {tex} does not load as an image ({type(e).__name__}); pass --untextured to import the shape alone") from e
    return missing


def _plain_appearance(mesh, warnings: list[str], name: str) -> Material:
    """The look of a mesh imported without its texture: its vertex colours where the file has them, else its material's flat colour, else grey."""
    visual = mesh.visual
    if visual.kind in ("vertex", "face"):
        return _appearance(mesh, name, warnings)[1]
    rgb = np.full(3, 160.0)
    main = getattr(getattr(visual, "material", None), "main_color", None)
    if main is not None and len(main) >= 3:
        flat = np.asarray(main[:3], dtype=np.float64)
        if flat.min() <= 245:  # exporters' default white (Kd 1 1 1) says nothing of the look: keep the neutral grey
            rgb = flat
    return Material(vertex_colors=np.tile(np.clip(rgb, 0, 255).astype(np.uint8), (len(mesh.vertices), 1)))


def _load_trimesh(mesh_path: Path):
    import trimesh

    try:
        loaded = trimesh.load(mesh_path, force="mesh", process=False)
    except Exception as e:  # trimesh raises assorted errors for malformed files
        raise ImportProblem(f"{mesh_path.name} could not be read as a mesh ({type(e).__name__}: {e})") from e
    if not isinstance(loaded, trimesh.Trimesh) or len(getattr(loaded, "faces", ())) == 0:
        raise ImportProblem(f"{mesh_path.name} has no faces (a point cloud or an empty file?); a triangle mesh is needed")
    return loaded


def _appearance(mesh, name: str, warnings: list[str]) -> tuple[np.ndarray | None, Material]:
    """(uv, material) from a trimesh visual: a texture if there is one, else vertex colours, else grey."""
    visual = mesh.visual
    if visual.kind == "texture" and getattr(visual, "uv", None) is not None:
        material = visual.material
        image = getattr(material, "image", None)
        if image is None:
            image = getattr(material, "baseColorTexture", None)
        if image is not None:
            tex = np.asarray(image.convert("RGB"), dtype=np.uint8)
            uv = np.asarray(visual.uv, dtype=np.float64)
            if len(uv) != len(mesh.vertices):
                raise ImportProblem(f"{name}: texture coordinates do not match the vertices")
            # Repeat-wrapped UVs are folded into [0, 1]; the renderer samples with repeat anyway.
            uv = np.where((uv < 0) | (uv > 1), uv - np.floor(uv), uv)
            return uv.astype(np.float32), Material(texture=tex)
        warnings.append(f"{name}: the material has no texture image; using its flat colour")
        colour = np.asarray(getattr(material, "main_color", (180, 180, 180, 255)))[:3]
        return None, Material(vertex_colors=np.tile(colour.astype(np.uint8), (len(mesh.vertices), 1)))
    if visual.kind == "vertex":
        vc = np.asarray(visual.vertex_colors)[:, :3].astype(np.uint8)
        return None, Material(vertex_colors=vc)
    if visual.kind == "face":
        # Per-face colours: average onto vertices (the renderer interpolates per vertex).
        fc = np.asarray(visual.face_colors)[:, :3].astype(np.float64)
        acc = np.zeros((len(mesh.vertices), 3))
        cnt = np.zeros(len(mesh.vertices))
        for k in range(3):
            np.add.at(acc, mesh.faces[:, k], fc)
            np.add.at(cnt, mesh.faces[:, k], 1)
        vc = (acc / np.maximum(cnt, 1)[:, None]).round().astype(np.uint8)
        return None, Material(vertex_colors=vc)
    warnings.append(f"{name}: no texture or colours; it renders grey and only its shape can be learned")
    return None, Material(vertex_colors=np.full((len(mesh.vertices), 3), 160, np.uint8))


def _check_units(name: str, extents_m: np.ndarray, scale: float) -> None:
    largest = float(extents_m.max())
    if largest > MAX_EXTENT_M:
        for factor, unit in ((0.001, "millimetres"), (0.01, "centimetres")):
            if MIN_EXTENT_M <= largest * factor <= MAX_EXTENT_M:
                raise ImportProblem(
                    f"{name} is {largest:.1f} m across, too big for a tabletop object; if the file is in {unit}, "
                    f"pass --scale {factor * scale:g}"
                )
        raise ImportProblem(f"{name} is {largest:.1f} m across, too big for a tabletop object; pass --scale to convert its units")
    if largest < MIN_EXTENT_M:
        factor = 1000.0 if largest * 1000 <= MAX_EXTENT_M else 100.0
        raise ImportProblem(
            f"{name} is {largest * 1000:.2f} mm across, too small to see; if the file is not in metres, "
            f"try --scale {factor * scale:g}"
        )


def import_model(
    path: str | Path,
    name: str | None = None,
    *,
    obj_id: int | None = None,
    scale: float | None = None,
    symmetry: Symmetry | str | None = None,
    mass: float | None = None,
    untextured: bool = False,
) -> ImportResult:
    """Read a model from ``path`` into an :class:`ObjectModel` (nothing is written anywhere).

    A texture the file names that is absent (8 of 10 YCB scans a user tried) is no
    error: the object is imported untextured, with a one-line warning. Untextured
    (``untextured``, or the texture absent), the catalog look the networks learn from
    is the file's vertex colours, else a plain albedo: the auto-encoder learns shading
    and silhouette, and ``selfpose learn`` teaches the networks its real look from the
    robot's labels. Where the texture exists, the physical look (what the simulated
    world shows) keeps it, as the real object would.

    Args:
        path: a mesh file, a YCB object or ``google_16k`` folder, or a BOP ``models/`` folder.
        name: catalog name (lower-case letters, digits, ``_``, ``-``); defaults to the folder/file stem.
        obj_id: which object of a BOP ``models/`` folder.
        scale: multiply file coordinates by this to get metres (overrides the layout's default:
            1 for OBJ/PLY/GLB and YCB, 0.001 for BOP).
        symmetry: symmetry class; defaults to what ``models_info.json`` records, else none.
        mass: kilograms; defaults to volume × 600 kg/m³ (a note says it is estimated).
        untextured: import the geometry alone, whatever texture the file has (see above).

    Raises:
        ImportProblem: the input cannot become a usable model (one-line reason).
    """
    path = Path(path).expanduser()
    source = _resolve_source(path, obj_id)
    if name is None:
        stem = path.name if path.is_dir() else path.stem
        if stem == "google_16k":
            stem = path.parent.name
        if source.kind == "bop":
            stem = f"{source.mesh_path.parent.parent.name or 'bop'}_{source.mesh_path.stem}"
        name = re.sub(r"[^a-z0-9_\-]+", "_", stem.lower()).strip("_-") or "object"
    if not NAME_PATTERN.match(name):
        raise ImportProblem(f"invalid name {name!r}: use lower-case letters, digits, '_' and '-' (at most 64)")
    if scale is not None and not (np.isfinite(scale) and scale > 0):
        raise ImportProblem(f"--scale must be a positive number, got {scale}")
    if mass is not None and not (np.isfinite(mass) and mass > 0):
        raise ImportProblem(f"--mass must be a positive number of kilograms, got {mass}")

    missing = _missing_textures(source.mesh_path, untextured)
    mesh = _load_trimesh(source.mesh_path)
    warnings: list[str] = []
    notes: list[str] = []
    uv, physical = _appearance(mesh, name, [] if untextured or missing else warnings)
    material = physical
    if missing or untextured:
        material = _plain_appearance(mesh, [], name)
        plain = "its vertex colours" if mesh.visual.kind in ("vertex", "face") else "a plain albedo"
        why = f"{source.mesh_path.name} names {', '.join(missing)}, which does not exist" if missing else "imported untextured"
        warnings.append(f"{name}: {why}; the networks learn its shape and shading ({plain}); `selfpose learn {name}` teaches them its real look")
        notes.append(f"untextured: catalog look {plain}" + ("; the world shows the file's texture" if physical.texture is not None else ""))
        if physical.texture is None:
            physical, uv = material, None

    factor = source.scale if scale is None else float(scale)
    vertices = np.asarray(mesh.vertices, dtype=np.float64) * factor
    if not np.isfinite(vertices).all():
        raise ImportProblem(f"{source.mesh_path.name} has non-finite vertex coordinates")
    extents = vertices.max(0) - vertices.min(0)
    _check_units(name, extents, factor)

    import trimesh

    geometry = trimesh.Trimesh(vertices, mesh.faces, process=False)
    welded = geometry.copy()
    welded.merge_vertices(merge_tex=True, merge_norm=True)
    watertight = bool(welded.is_watertight and welded.is_winding_consistent)
    if not watertight:
        text = (
            f"{name}: mesh is not watertight; the SDF sign used by pose refinement, the physics collision shape "
            "and the estimated mass are approximate"
        )
        warnings.append(text)
        notes.append("not watertight: SDF sign, collision shape and mass are approximate")
    if mass is None:
        volume = abs(float(welded.volume)) if watertight else float(welded.convex_hull.volume)
        mass = max(volume * DEFAULT_DENSITY, 0.005)
        notes.append(f"mass estimated from volume at {DEFAULT_DENSITY:g} kg/m³")
    centre = 0.5 * (vertices.max(0) + vertices.min(0))
    if np.linalg.norm(centre) > 0.5 * float(extents.max()):
        warnings.append(f"{name}: the model's origin lies outside its body ({np.round(centre, 3)} m from the bounding-box centre)")
    if len(mesh.faces) > 200_000:
        warnings.append(f"{name}: {len(mesh.faces)} triangles; rendering will be slow (decimate to under 50k)")

    sym = Symmetry(symmetry) if symmetry is not None else (source.symmetry or Symmetry.NONE)
    normals = np.asarray(geometry.vertex_normals, dtype=np.float32)
    model = ObjectModel(
        name=name,
        vertices=vertices,
        faces=np.asarray(mesh.faces),
        normals=normals,
        uv=uv,
        catalog=material,
        physical=physical,
        symmetry=sym,
        mass=float(mass),
        size=extents,
        source=f"import:{source.kind}:{source.mesh_path.resolve()}",
        notes=tuple(notes),
    )
    return ImportResult(model, warnings)
