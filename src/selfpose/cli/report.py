"""``selfpose report``: a run's result documents as one self-contained HTML page and a markdown twin."""

from __future__ import annotations

from pathlib import Path
from typing import Annotated

import typer


def report(
    run_dir: Annotated[Path, typer.Argument(help="Run folder whose results/<name>.json documents the experiments wrote.")],
    out: Annotated[Path | None, typer.Option("--out", help="HTML file to write (default RUN_DIR/report/report.html); report.md goes beside it.")] = None,
    title: Annotated[str | None, typer.Option("--title", help="Title of the page (default: the run folder's name).")] = None,
) -> None:
    """Write the run's report: tables, plots and images in one HTML file that works offline, and report.md."""
    from selfpose.evaluate.report import missing_images, write_report

    html_path, md_path = write_report(run_dir, out, title=title)
    for problem in missing_images(run_dir):
        typer.echo(f"warning: image not shown: {problem}", err=True)
    typer.echo(f"report: {html_path}")
    typer.echo(f"markdown: {md_path}")
