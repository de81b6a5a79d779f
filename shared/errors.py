"""Typed failures of the navigation system: the root of the one hierarchy.

Every failure the system can report is an :class:`IspaceError`. The ones more than one
process can meet are here; those only the server reports are in :mod:`server.errors`.
Each class declares ``code``, the name a program tests (the ``error`` of an HTTP error
body, the ``code`` of a wire error message), and ``fault``, whose fault it is, as h11
does: ``"remote"`` means the caller sent something we cannot use (fix the input),
``"local"`` means we failed. What a class becomes elsewhere is said in one place each,
never by string matching: its HTTP status and WebSocket close code in the one table
``server.api.errors.STATUS``; the ``ispace`` command prints it as one line.
"""

from __future__ import annotations

from typing import ClassVar, Literal

Fault = Literal["local", "remote"]


class IspaceError(Exception):
    """Base of every typed failure; ``str(err)`` is a message a person can act on."""

    fault: ClassVar[Fault] = "remote"
    code: ClassVar[str] = "error"


class BadImage(IspaceError):
    """An image that cannot be decoded, is empty, or is too large."""

    code = "bad_image"


class BadMap(IspaceError):
    """A grid map file that does not follow the Moving AI octile format."""

    code = "bad_map"


class NoFreeSpace(IspaceError):
    """A map in which no cell is free, so nothing can be planned."""

    code = "no_free_space"


class GoalOutOfBounds(IspaceError):
    """A goal that lies outside the map."""

    code = "goal_out_of_bounds"


class GoalOccupied(IspaceError):
    """A goal that lies on a blocked (configuration-space obstacle) cell."""

    code = "goal_occupied"


class GoalUnreachable(IspaceError):
    """A goal that the start cannot reach: a barrier separates them (paper III.C)."""

    code = "goal_unreachable"


class StartOutOfBounds(IspaceError):
    """A start position that lies outside the map."""

    code = "start_out_of_bounds"


class StartOccupied(IspaceError):
    """A start position on a blocked cell."""

    code = "start_occupied"


class InvalidParameter(IspaceError):
    """A parameter value that is out of range or malformed."""

    code = "invalid_parameter"


class SolverFailed(IspaceError):
    """The numerical solver failed; this is our fault, not the caller's."""

    fault = "local"
    code = "solver_failed"


class ProcessNotReady(IspaceError):
    """A child process (the server, a UGV, the camera) did not become ready in time:
    it died at start-up or the machine is too busy. Nothing was wrong with the input."""

    fault = "local"
    code = "process_not_ready"


class UnreadableInput(IspaceError):
    """An input file that is missing or cannot be read."""

    code = "unreadable_input"


class InvalidUGVId(InvalidParameter):
    """A UGV id that breaks the one id rule (:mod:`shared.ids`)."""

    code = "invalid_ugv_id"


class WireError(IspaceError):
    """A message that does not follow the wire format (the sender's fault)."""

    code = "bad_message"
