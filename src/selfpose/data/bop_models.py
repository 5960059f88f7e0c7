"""An object model as BOP's ``models/`` files: a PLY mesh in millimetres and its ``models_info.json`` entry.

The PLY is binary little-endian with per-vertex ``x y z`` (float, mm), ``nx ny
nz`` (float), and either ``texture_u texture_v`` (float, v up) with a
``comment TextureFile obj_XXXXXX.png`` beside it, or ``red green blue``
(uchar); faces are ``list uchar int vertex_indices``. These are the types the
BOP toolkit's ``inout.load_ply`` reads. The look written is the catalog look
(what the system knows of the object).

Symmetries follow BOP's conventions: ``symmetries_discrete`` are flattened
4×4 transforms of the model frame (translation in mm) that leave the model
unchanged, identity not listed; ``symmetries_continuous`` are ``{"axis",
"offset"}`` with offset a point on the axis in mm. selfpose's discrete groups
(:func:`selfpose.objects.symmetry.symmetry_rotations`) rotate about the
bounding-box centre c, so each becomes ``[R | c − R c]``; an ``AXIAL`` object
turns about its z axis through c, and its discrete rotations about z are
already in the continuous group.
"""

from __future__ import annotations

import io

import numpy as np

from selfpose.data.bop import MM_PER_M
from selfpose.objects.model import ObjectModel, Symmetry
from selfpose.objects.symmetry import symmetry_rotations

_Z_AXIS = np.array([0.0, 0.0, 1.0])


def model_file_stem(obj_id: int) -> str:
    return f"obj_{int(obj_id):06d}"


def symmetry_transforms(model: ObjectModel) -> tuple[np.ndarray, list[tuple[np.ndarray, np.ndarray]]]:
    """(discrete (G, 4, 4) transforms in metres, identity left out; continuous [(axis (3,), offset (3,) metres)]) of ``model``."""
    centre = 0.5 * (model.vertices.max(0) + model.vertices.min(0)).astype(np.float64)
    continuous = [(_Z_AXIS.copy(), centre.copy())] if model.symmetry is Symmetry.AXIAL else []
    discrete = []
    for R in symmetry_rotations(model):
        if np.allclose(R, np.eye(3)):
            continue
        if continuous and np.allclose(R @ _Z_AXIS, _Z_AXIS):  # a turn about z: part of the continuous group
            continue
        T = np.eye(4)
        T[:3, :3], T[:3, 3] = R, centre - R @ centre
        discrete.append(T)
    return (np.array(discrete) if discrete else np.zeros((0, 4, 4))), continuous


def models_info_entry(model: ObjectModel) -> dict:
    """``models_info.json`` entry of ``model``: diameter, ``min_*``, ``size_*`` and symmetries, all in millimetres."""
    lo = model.vertices.min(0).astype(np.float64) * MM_PER_M
    size = model.extents * MM_PER_M
    entry = {
        "diameter": float(model.diameter * MM_PER_M),
        "min_x": float(lo[0]), "min_y": float(lo[1]), "min_z": float(lo[2]),
        "size_x": float(size[0]), "size_y": float(size[1]), "size_z": float(size[2]),
    }
    discrete, continuous = symmetry_transforms(model)
    if len(discrete):
        mm = discrete.copy()
        mm[:, :3, 3] *= MM_PER_M
        entry["symmetries_discrete"] = [np.round(T, 12).reshape(16).tolist() for T in mm]
    if continuous:
        entry["symmetries_continuous"] = [{"axis": axis.tolist(), "offset": (offset * MM_PER_M).tolist()} for axis, offset in continuous]
    return entry


def ply_bytes(model: ObjectModel, texture_file: str | None = None) -> bytes:
    """The mesh of ``model`` as a binary PLY in millimetres; with ``texture_file`` (a file name beside it) its UVs, else vertex colours.

    A model with neither a catalog texture nor vertex colours cannot happen
    (:class:`~selfpose.objects.model.Material` needs one); ``texture_file`` is
    required exactly when the catalog look is a texture.
    """
    textured = model.catalog.texture is not None
    if textured != (texture_file is not None):
        raise ValueError(f"{model.name}: pass texture_file exactly when the catalog look is a texture")
    n = len(model.vertices)
    fields = [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("nx", "<f4"), ("ny", "<f4"), ("nz", "<f4")]
    fields += [("texture_u", "<f4"), ("texture_v", "<f4")] if textured else [("red", "u1"), ("green", "u1"), ("blue", "u1")]
    vertex = np.zeros(n, dtype=fields)
    xyz = model.vertices.astype(np.float64) * MM_PER_M
    for i, axis in enumerate("xyz"):
        vertex[axis] = xyz[:, i]
        vertex["n" + axis] = model.normals[:, i]
    if textured:
        vertex["texture_u"], vertex["texture_v"] = model.uv[:, 0], model.uv[:, 1]
    else:
        for i, channel in enumerate(("red", "green", "blue")):
            vertex[channel] = model.catalog.vertex_colors[:, i]
    face = np.zeros(len(model.faces), dtype=[("n", "u1"), ("i", "<i4", (3,))])
    face["n"], face["i"] = 3, model.faces
    header = ["ply", "format binary_little_endian 1.0", f"comment selfpose model {model.name} {model.short_hash} (millimetres)"]
    if textured:
        header.append(f"comment TextureFile {texture_file}")
    header.append(f"element vertex {n}")
    ply_type = {"<f4": "float", "u1": "uchar"}
    header += [f"property {ply_type[dtype]} {name}" for name, dtype in fields]
    header += [f"element face {len(model.faces)}", "property list uchar int vertex_indices", "end_header"]
    return ("\n".join(header) + "\n").encode("ascii") + vertex.tobytes() + face.tobytes()


def model_files(model: ObjectModel, obj_id: int) -> dict[str, bytes]:
    """File name → bytes of ``model``'s files in ``models/``: ``obj_XXXXXX.ply`` and, when textured, ``obj_XXXXXX.png``."""
    from PIL import Image

    stem = model_file_stem(obj_id)
    if model.catalog.texture is None:
        return {f"{stem}.ply": ply_bytes(model)}
    buf = io.BytesIO()
    Image.fromarray(model.catalog.texture).save(buf, format="PNG")
    return {f"{stem}.ply": ply_bytes(model, f"{stem}.png"), f"{stem}.png": buf.getvalue()}
