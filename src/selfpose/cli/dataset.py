"""``selfpose dataset``: what a self-labelled BOP dataset holds, and a contact sheet of its labels."""

from __future__ import annotations

import contextlib
from collections.abc import Iterator
from pathlib import Path
from typing import Annotated

import typer

from selfpose.cli.common import UserError
from selfpose.data.bop import DEFAULT_SPLIT
from selfpose.data.frame_files import FrameFileError

app = typer.Typer(help="Self-labelled datasets in the BOP format: count them, look at their labels.", no_args_is_help=True)

RootArgument = Annotated[Path, typer.Argument(help="Dataset root (camera.json, models/, objects.json, <split>/).")]
SplitOption = Annotated[str, typer.Option("--split", help="Split folder of the scenes.")]


@contextlib.contextmanager
def _dataset_errors() -> Iterator[None]:
    """Turn the data layer's file errors into one-line user errors."""
    try:
        yield
    except FrameFileError as e:  # DatasetError is one
        raise UserError(str(e)) from e


@app.command("stats")
def stats(root: RootArgument, split: SplitOption = DEFAULT_SPLIT) -> None:
    """Count the scenes, images and labelled instances of ROOT, per object."""
    from rich.console import Console
    from rich.table import Table

    from selfpose.data.bop import dataset_stats, object_names

    with _dataset_errors():
        s = dataset_stats(root, split)
        ids = {name: obj_id for obj_id, name in object_names(root).items()}
    table = Table()
    for col, justify in (("object", "left"), ("obj_id", "right"), ("instances", "right"), ("mean visible", "right")):
        table.add_column(col, justify=justify, no_wrap=True)
    for name, count in s.instances_per_object.items():
        visib = s.mean_visib_fract.get(name)
        table.add_row(name, str(ids.get(name, "—")), f"{count:,}", "—" if visib is None else f"{100 * visib:.0f}%")
    console = Console()
    if not console.is_terminal:
        console.width = 120  # a pipe or file: do not squeeze the table into 80 columns
    console.print(f"{root} ({split}): {s.scenes:,} scenes, {s.images:,} images, {s.instances:,} instances")
    if s.instances_per_object:
        console.print(table)


@app.command("show")
def show(
    root: RootArgument,
    out: Annotated[Path, typer.Option("--out", help="PNG file to write.")] = Path("out/dataset.png"),
    count: Annotated[int, typer.Option("--count", min=1, help="Frames on the sheet, spread evenly over the dataset.")] = 12,
    columns: Annotated[int, typer.Option("--columns", min=1, help="Frames per row.")] = 4,
    tile_width: Annotated[int, typer.Option("--tile-width", min=16, help="Width of each frame on the sheet, pixels.")] = 320,
    split: SplitOption = DEFAULT_SPLIT,
) -> None:
    """Write a contact sheet of ROOT: saved frames with each label's outline and object name."""
    from PIL import Image

    from selfpose.data.bop_sheet import contact_sheet
    from selfpose.render.contact_sheet import save_png

    if out.suffix.lower() != ".png":
        raise UserError(f"--out must end in .png, got {out}")
    with _dataset_errors():
        sheet = contact_sheet(root, count=count, columns=columns, tile_width=tile_width, split=split)
    save_png(Image.fromarray(sheet), out)
    typer.echo(f"wrote {out}")
