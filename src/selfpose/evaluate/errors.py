"""Errors of evaluation and the report; a light module so the CLI's error handling imports no plotting."""

from __future__ import annotations


class ReportError(RuntimeError):
    """A report cannot be written (no such run folder, no result documents, a broken document); one line for the user."""
