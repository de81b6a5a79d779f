"""The failures only the server reports, in one module (the rest of the hierarchy is in
:mod:`shared.errors`; ``UGVNotFound`` stays beside the localizer that raises it).

These are pure: nothing here knows HTTP or WebSockets. What each failure becomes on
the wire, its HTTP status and WebSocket close code, is the one table
``server.api.errors.STATUS``. The modules that raise them (the runtime, the Navigator,
the run store) re-export them under their old names.
"""

from __future__ import annotations

from shared.errors import IspaceError

# -- the runtime: requests that the server's current state refuses --------------------


class NotReady(IspaceError):
    """The request needs something the server does not have yet (a camera frame)."""

    code = "not_ready"


class UnknownUGV(IspaceError):
    """No UGV of that id has connected (or it left and was forgotten)."""

    code = "unknown_ugv"


class NotFound(IspaceError):
    """What the request names is not there (yet). Its subclasses say what; on the wire
    they share the one code ``not_found`` (the API's contract, docs/api.md)."""

    code = "not_found"


class NoRun(NotFound):
    """No stored run has that id."""


class NoPlan(NotFound):
    """The UGV has no plan: no goal was set, or it was reached or cancelled."""


class NoWorkspace(NotFound):
    """Neither an uploaded workspace image nor a camera frame has given a map yet."""


class NoLiveView(NotFound):
    """The live world is off: the map is the workspace image's alone."""


class Unauthorized(IspaceError):
    """The request lacks the server's bearer token, or presents another."""

    code = "unauthorized"


class UploadTooLarge(IspaceError):
    """An upload larger than the server takes (``max_upload_bytes``)."""

    code = "too_large"


class UnsupportedMediaType(IspaceError):
    """An upload whose content type the route does not take."""

    code = "unsupported_media_type"


class UGVBusy(IspaceError):
    """A UGV connection the server will not take: one of that id is connected already,
    or the server follows as many UGVs as it may."""

    code = "ugv_busy"


class GoalCancelled(IspaceError):
    """A goal cancelled (Stop) before its plan was ready."""

    code = "goal_cancelled"


class WorkspaceBusy(IspaceError):
    """Another workspace image is being processed: one at a time keeps memory bounded."""

    code = "workspace_busy"


class ExportBusy(IspaceError):
    """Another run is being exported as MCAP: one at a time bounds what exports take
    from the UGVs' server (memory, a core)."""

    code = "export_busy"


class GoalRateLimited(IspaceError):
    """More goals for one UGV than the server takes (server.rate_limit); the next is
    taken ``retry_after_s`` from now."""

    code = "rate_limited"

    def __init__(self, message: str, retry_after_s: float = 1.0) -> None:
        super().__init__(message)
        self.retry_after_s = retry_after_s


class WorkspaceReplaced(IspaceError):
    """The run ended because a new workspace image replaced the map it was planned on."""

    code = "workspace_replaced"


# -- the Navigator: the command link ----------------------------------------------


class UGVLinkDown(IspaceError):
    """The UGV's command link is down: nothing sent would reach it."""

    code = "ugv_link_down"


class LinkTooSlow(IspaceError):
    """The UGV refuses the commands as older than its limit: the link is too slow to
    drive on. The UGV stays stopped until commands arrive fresh enough again."""

    code = "link_too_slow"


class PoseJumped(IspaceError):
    """The camera shows the UGV where it could not have driven (server.pose_gate): the
    detections are refused, and the UGV is lost until it is seen within reach again."""

    code = "pose_jumped"


class InvalidTransition(IspaceError):
    """An event that the current state does not accept: a bug in the caller."""

    fault = "local"
    code = "invalid_transition"


# -- the run store ------------------------------------------------------------------


class StoreUnavailable(IspaceError):
    """The run store's file cannot be opened, read or written."""

    fault = "local"
    code = "store_unavailable"
