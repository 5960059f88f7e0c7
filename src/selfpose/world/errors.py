"""Errors of the simulated world. Each message is one line meant for the user.

Every failing world operation leaves the world as it was before the call (or
in a safe state such as "arm holding still"), so the caller can go on.
"""

from __future__ import annotations

from selfpose.interfaces import CommandRefused, Unreachable


class WorldError(CommandRefused):
    """A world operation failed; the message says why in one line."""


class UnknownObject(WorldError):
    """An object name that the catalog does not know."""


class WorkspaceFull(WorldError):
    """The requested objects do not fit on the free part of the table."""


class UnreachablePose(WorldError, Unreachable):
    """No joint configuration within the limits puts the hand or camera at the requested pose."""


class FrameNotRecorded(WorldError):
    """The oracle has no record of a frame (not from this world, or too old)."""
