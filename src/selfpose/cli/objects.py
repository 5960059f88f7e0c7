"""``selfpose objects``: list, show and import catalog objects."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import CacheOption, UserError

app = typer.Typer(help="The object catalog: list, show, add real models.", no_args_is_help=True)


@app.command("list")
def list_objects(cache: CacheOption = None) -> None:
    """List every catalog object with its size, mass, symmetry and content hash."""
    from rich.console import Console
    from rich.table import Table

    from selfpose.objects.catalog import Catalog
    from selfpose.objects.ycb import ycb_spec

    catalog = Catalog(cache)
    catalog.build_all(progress=True)
    table = Table(title=f"selfpose catalog ({catalog.root})")
    for col in ("name", "source", "size (mm)", "mass (kg)", "symmetry", "world differs by", "hash"):
        table.add_column(col, no_wrap=True)
    builtin = set(catalog.builtin_names())
    for name in catalog.names():
        model = catalog.get(name)
        size = "×".join(f"{s * 1000:.0f}" for s in model.extents)
        differs = ycb_spec(name).world_difference if name in builtin else "—"
        table.add_row(
            name,
            "built-in" if name in builtin else "imported",
            size,
            f"{model.mass:.3f}",
            model.symmetry.value,
            (differs or "—").replace("_", " "),
            model.short_hash[:8],
        )
    console = Console()
    if not console.is_terminal:
        console.width = 120  # a pipe or file: do not squeeze the table into 80 columns
    console.print(table)


@app.command("show")
def show(
    name: str,
    out: Annotated[Path, typer.Option("--out", help="PNG file to write.")] = Path("out/object.png"),
    size: Annotated[int, typer.Option(help="Pixel size of each view.")] = 256,
    cache: CacheOption = None,
) -> None:
    """Render NAME from several views, catalog look above and physical look below, into a PNG."""
    from selfpose.objects.catalog import Catalog
    from selfpose.render.contact_sheet import object_sheet, save_png

    if out.suffix.lower() != ".png":
        raise UserError(f"--out must end in .png, got {out}")
    model = Catalog(cache).get(name)
    save_png(object_sheet(model, view_size=size), out)
    typer.echo(f"wrote {out}")


@app.command("add")
def add(
    path: Annotated[Path, typer.Argument(help="Mesh file (OBJ/PLY/GLB), YCB object folder, or BOP models/ folder.")],
    name: Annotated[str | None, typer.Option("--name", help="Catalog name (default: from the path).")] = None,
    obj_id: Annotated[int | None, typer.Option("--obj-id", help="Object id inside a BOP models/ folder.")] = None,
    scale: Annotated[float | None, typer.Option("--scale", help="Multiply file units by this to get metres.")] = None,
    symmetry: Annotated[str | None, typer.Option("--symmetry", help="none, axial or discrete.")] = None,
    mass: Annotated[float | None, typer.Option("--mass", help="Mass in kg (default: estimated from volume).")] = None,
    overwrite: Annotated[bool, typer.Option("--overwrite", help="Replace an object of the same name.")] = False,
    untextured: Annotated[bool, typer.Option("--untextured", help="Import the geometry alone (vertex colours or a plain albedo); an absent texture does this with a warning.")] = False,
    train: Annotated[bool, typer.Option("--train/--no-train", help="Also train its auto-encoder and build its codebook.")] = True,
    profile: Annotated[str, typer.Option("--profile", help="Training profile for --train: quick or paper.")] = "quick",
    cache: CacheOption = None,
) -> None:
    """Import a real object model into the catalog, and train what the new object needs.

    Per object, the system needs an auto-encoder and a codebook (trained and built
    here unless --no-train); the profile's newest model set is registered again with
    the new object known by its auto-encoder only, so that estimation, collection and
    grasping take it at once. `selfpose learn NAME` then teaches the segmentation its class.
    """
    from selfpose.objects.catalog import Catalog
    from selfpose.objects.importer import import_model
    from selfpose.objects.model import Symmetry

    if symmetry is not None and symmetry not in {v.value for v in Symmetry}:
        raise UserError(f"--symmetry must be one of none, axial, discrete; got {symmetry!r}")
    result = import_model(path, name, obj_id=obj_id, scale=scale, symmetry=symmetry, mass=mass, untextured=untextured)
    for warning in result.warnings:
        typer.echo(f"warning: {warning}", err=True)
    entry = Catalog(cache).add(result.model, overwrite=overwrite)
    m = result.model
    size = " × ".join(f"{s * 1000:.0f}" for s in m.extents)
    typer.echo(f"added {m.name}: {len(m.faces)} triangles, {size} mm, {m.mass:.3f} kg, symmetry {m.symmetry.value} → {entry}")
    if train:
        _add_to_networks(m, profile, cache)


def _add_to_networks(model, profile: str, cache) -> None:
    """Train the new object's auto-encoder and codebook and register the profile's newest set with it (auto-encoder only)."""
    import time

    from selfpose.objects.catalog import Catalog
    from selfpose.train.perception import add_object, object_networks, resolve_set
    from selfpose.train.profiles import get_profile
    from selfpose.train.registry import RegistryError

    try:
        prof = get_profile(profile)
    except ValueError as e:
        raise UserError(str(e)) from e
    try:
        parent = resolve_set(prof, None, Catalog(cache), cache)
    except RegistryError:
        parent = None
    if parent is None:
        ckpt = object_networks(model, prof, cache_dir=cache)
        typer.echo(f"trained its auto-encoder ({ckpt}) and built its codebook; the {prof.name} profile has no trained networks yet to add it to "
                   f"(`selfpose train perception --profile {prof.name} --object {model.name} ...` trains them with it)")
        return
    t0 = time.perf_counter()
    try:
        entry = add_object(parent, model, prof, cache_dir=cache)
    except ValueError as e:
        raise UserError(str(e)) from e
    typer.echo(f"trained its auto-encoder and built its codebook ({time.perf_counter() - t0:.0f} s); registered model set {entry.name} "
               f"({len(entry.segmented)} objects segmented, {', '.join(entry.unsegmented)} by auto-encoder only)")
    typer.echo(f"estimate, collect and grasp take {model.name} now (found from depth); to teach the segmentation its look: selfpose learn {model.name}")


@app.command("remove")
def remove(name: str, cache: CacheOption = None) -> None:
    """Remove an imported object from the catalog (built-in objects cannot be removed)."""
    from selfpose.objects.catalog import Catalog

    Catalog(cache).remove(name)
    typer.echo(f"removed {name}")
