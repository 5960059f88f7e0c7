"""Shared pieces of the CLI: user-facing errors and options used by several groups."""

from __future__ import annotations

import sys
from pathlib import Path
from typing import Annotated

import typer

CacheOption = Annotated[
    Path | None,
    typer.Option("--cache", help="Cache directory (default: $SELFPOSE_CACHE or ~/.cache/selfpose)."),
]


class UserError(Exception):
    """An error caused by the user's input; printed as one line without a traceback."""


def user_error_types() -> tuple[type[BaseException], ...]:
    from selfpose.collect.errors import CollectError
    from selfpose.data.frame_files import FrameFileError
    from selfpose.evaluate.errors import ReportError
    from selfpose.objects.catalog import CatalogError
    from selfpose.objects.importer import ImportProblem
    from selfpose.perception.checkpoint import CheckpointError
    from selfpose.render.context import RendererUnavailable
    from selfpose.train.registry import RegistryError
    from selfpose.world.errors import WorldError

    return (UserError, CatalogError, ImportProblem, RendererUnavailable, CheckpointError, WorldError, CollectError, FrameFileError, ReportError, RegistryError)


def run_guarded(app: typer.Typer) -> None:
    """Run the typer app, turning the project's user-facing errors into one line on stderr."""
    errors = user_error_types()
    try:
        app(standalone_mode=True)
    except errors as e:
        print(f"error: {e}", file=sys.stderr)
        sys.exit(1)
