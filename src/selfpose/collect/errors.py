"""Errors of the collection loop; each message is one line meant for the user."""

from __future__ import annotations


class CollectError(RuntimeError):
    """A collection run cannot start or go on; the message says why in one line."""
