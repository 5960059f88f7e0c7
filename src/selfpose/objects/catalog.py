"""The object catalog: the built-in YCB proxies plus whatever the user imported, cached on disk.

Layout under the cache directory::

    objects/<name>/model.npz      arrays: vertices, faces, normals, uv, textures, vertex colours
    objects/<name>/meta.json      name, symmetry, mass, size, source, notes, content hash, generator
    objects/<name>/looks/<id>.npz a catalog look learned later (vertex colours; ``selfpose learn``), with <id>.json

A look replaces the catalog material alone (geometry and the world's look stay):
``get(name, look=id)`` is the model as a model set that learned that look sees it.

Built-in objects are generated on first use and rebuilt when the generator's
version changes. Each entry is written atomically (a temporary directory and
one rename), so an interrupted build never leaves a half-written object.
"""

from __future__ import annotations

import hashlib
import io
import json
import os
from pathlib import Path

import numpy as np

from selfpose.cache import atomic_directory, atomic_write_bytes, resolve_cache_dir
from selfpose.objects.model import Material, ObjectModel, Symmetry, with_look

FORMAT_VERSION = 1


class CatalogError(Exception):
    """A catalog operation failed; the message is one line meant for the user."""


def _material_arrays(prefix: str, mat: Material) -> dict[str, np.ndarray]:
    out = {}
    if mat.texture is not None:
        out[f"{prefix}_texture"] = mat.texture
    if mat.vertex_colors is not None:
        out[f"{prefix}_vertex_colors"] = mat.vertex_colors
    return out


def _material_meta(mat: Material) -> dict:
    return {"specular": mat.specular, "shininess": mat.shininess, "metallic": mat.metallic}


def save_model(model: ObjectModel, directory: Path, generator: str = "") -> None:
    """Write ``model`` into ``directory`` (created; replaced atomically if present)."""
    arrays = {"vertices": model.vertices, "faces": model.faces, "normals": model.normals}
    if model.uv is not None:
        arrays["uv"] = model.uv
    arrays.update(_material_arrays("catalog", model.catalog))
    arrays.update(_material_arrays("physical", model.physical))
    meta = {
        "format": FORMAT_VERSION,
        "name": model.name,
        "symmetry": model.symmetry.value,
        "mass": model.mass,
        "size": [float(s) for s in model.size],
        "source": model.source,
        "notes": list(model.notes),
        "catalog_material": _material_meta(model.catalog),
        "physical_material": _material_meta(model.physical),
        "content_hash": model.content_hash,
        "diameter": model.diameter,
        "generator": generator,
    }
    with atomic_directory(directory) as tmp:
        buf = io.BytesIO()
        np.savez_compressed(buf, **arrays)
        (tmp / "model.npz").write_bytes(buf.getvalue())
        (tmp / "meta.json").write_text(json.dumps(meta, indent=2))


def read_meta(directory: Path) -> dict:
    return json.loads((Path(directory) / "meta.json").read_text())


def load_model(directory: Path) -> ObjectModel:
    """Read a model written by :func:`save_model`; verifies its content hash."""
    directory = Path(directory)
    try:
        meta = read_meta(directory)
        with np.load(directory / "model.npz") as z:
            arrays = {k: z[k] for k in z.files}
    except (OSError, ValueError, KeyError) as e:
        raise CatalogError(f"catalog entry {directory} is unreadable ({e}); remove it to rebuild") from e

    def material(prefix: str) -> Material:
        m = meta[f"{prefix}_material"]
        return Material(
            texture=arrays.get(f"{prefix}_texture"),
            vertex_colors=arrays.get(f"{prefix}_vertex_colors"),
            specular=m["specular"],
            shininess=m["shininess"],
            metallic=m["metallic"],
        )

    model = ObjectModel(
        name=meta["name"],
        vertices=arrays["vertices"],
        faces=arrays["faces"],
        normals=arrays["normals"],
        uv=arrays.get("uv"),
        catalog=material("catalog"),
        physical=material("physical"),
        symmetry=Symmetry(meta["symmetry"]),
        mass=meta["mass"],
        size=np.array(meta["size"]),
        source=meta["source"],
        notes=tuple(meta.get("notes", ())),
    )
    if model.content_hash != meta["content_hash"]:
        raise CatalogError(f"catalog entry {directory} does not match its recorded hash; remove it to rebuild")
    return model


class Catalog:
    """The set of objects the system knows, backed by ``<cache>/objects``.

    ``get(name)`` returns a built-in proxy (building and caching it on first use)
    or an imported object. Models are kept in memory once loaded.
    """

    def __init__(self, cache_dir: str | os.PathLike | None = None):
        self.root = resolve_cache_dir(cache_dir) / "objects"
        self._loaded: dict[str, ObjectModel] = {}

    # -- names ---------------------------------------------------------------------------
    @staticmethod
    def builtin_names() -> list[str]:
        from selfpose.objects.ycb import YCB_NAMES

        return list(YCB_NAMES)

    def imported_names(self) -> list[str]:
        if not self.root.is_dir():
            return []
        builtin = set(self.builtin_names())
        names = []
        for d in sorted(self.root.iterdir()):
            if d.name.startswith(".") or d.name in builtin or not (d / "meta.json").is_file():
                continue
            names.append(d.name)
        return names

    def names(self) -> list[str]:
        return self.builtin_names() + self.imported_names()

    def __contains__(self, name: str) -> bool:
        return name in self.builtin_names() or (self.root / name / "meta.json").is_file()

    # -- access --------------------------------------------------------------------------
    def get(self, name: str, look: str | None = None) -> ObjectModel:
        """The object ``name``; with ``look``, with that learned catalog look (:meth:`add_look`) in place of its own."""
        if look:
            return self._with_look(name, look)
        if name in self._loaded:
            return self._loaded[name]
        if name in self.builtin_names():
            model = self._builtin(name)
        elif (self.root / name / "meta.json").is_file():
            model = load_model(self.root / name)
        else:
            raise CatalogError(f"unknown object {name!r}; known: {', '.join(self.names())}")
        self._loaded[name] = model
        return model

    def add_look(self, name: str, vertex_colors: np.ndarray, about: dict | None = None) -> str:
        """Store a learned catalog look of ``name`` ((V, 3) uint8 vertex colours); its id (a hash of the colours and the model)."""
        model = self.get(name)
        vc = np.ascontiguousarray(vertex_colors, dtype=np.uint8)
        if vc.shape != (len(model.vertices), 3):
            raise CatalogError(f"a look of {name} needs ({len(model.vertices)}, 3) vertex colours, got {vc.shape}")
        look = hashlib.sha256(model.content_hash.encode() + vc.tobytes()).hexdigest()[:12]
        folder = self.root / name / "looks"
        buf = io.BytesIO()
        np.savez_compressed(buf, vertex_colors=vc, model_hash=np.array(model.content_hash))
        atomic_write_bytes(folder / f"{look}.json", json.dumps({"model_hash": model.content_hash, **(about or {})}, indent=1).encode())
        atomic_write_bytes(folder / f"{look}.npz", buf.getvalue())
        return look

    def _with_look(self, name: str, look: str) -> ObjectModel:
        key = f"{name}@{look}"
        if key in self._loaded:
            return self._loaded[key]
        base = self.get(name)
        path = self.root / name / "looks" / f"{look}.npz"
        try:
            with np.load(path) as z:
                vc, made_for = z["vertex_colors"], str(z["model_hash"])
        except (OSError, ValueError, KeyError) as e:
            raise CatalogError(f"look {look} of {name} is missing or unreadable ({path}); learn it again with `selfpose learn {name}`") from e
        if made_for != base.content_hash:
            raise CatalogError(f"look {look} of {name} was learned for another version of its model; learn it again with `selfpose learn {name}`")
        model = with_look(base, vc, f"catalog look {look}: learned from the robot's labels")
        self._loaded[key] = model
        return model

    def _builtin(self, name: str) -> ObjectModel:
        from selfpose.objects.ycb import GENERATOR_VERSION, build_ycb_object

        entry = self.root / name
        if (entry / "meta.json").is_file():
            try:
                if read_meta(entry).get("generator") == GENERATOR_VERSION:
                    return load_model(entry)
            except (CatalogError, OSError, ValueError):
                pass  # stale or damaged: rebuild below
        model = build_ycb_object(name)
        save_model(model, entry, generator=GENERATOR_VERSION)
        return model

    def build_all(self, progress: bool = False) -> list[ObjectModel]:
        """Build (or load) every built-in object; shows a progress bar when asked."""
        from tqdm import tqdm

        names = self.builtin_names()
        return [self.get(n) for n in tqdm(names, desc="catalog", unit="obj", disable=not progress)]

    def add(self, model: ObjectModel, overwrite: bool = False) -> Path:
        """Store an imported model under its name; refuses to shadow a built-in or an existing entry."""
        if model.name in self.builtin_names():
            raise CatalogError(f"{model.name!r} is a built-in object name; choose another --name")
        entry = self.root / model.name
        if (entry / "meta.json").is_file() and not overwrite:
            raise CatalogError(f"an object named {model.name!r} already exists; pass --overwrite to replace it")
        save_model(model, entry, generator="import")
        self._loaded[model.name] = model
        return entry

    def remove(self, name: str) -> None:
        import shutil

        entry = self.root / name
        if name in self.builtin_names() or not entry.is_dir():
            raise CatalogError(f"no imported object named {name!r}")
        shutil.rmtree(entry)
        self._loaded.pop(name, None)
