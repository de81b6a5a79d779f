"""What the server shows of itself: typed, immutable snapshots.

A UGV's :class:`UGVStatus` is built by its Session once per frame tick, and when a plan
lands or the link changes (:meth:`server.session.Session.snapshot`); the routes, the
telemetry stream and the Foxglove view all read those same objects, so that reading
the status costs no tracing, no sorting and no locking, and all three always agree.
The models forbid unknown fields: a field is added here, with its description, or not
at all.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import TYPE_CHECKING, Literal

from pydantic import BaseModel, ConfigDict, Field

from shared.wire import CommandMsg

if TYPE_CHECKING:
    import numpy as np
    import numpy.typing as npt

    from server.planning.interfaces import Plan
    from server.vision.localize import PoseEstimate
    from server.vision.obstacles import ObstacleMap


class _Snapshot(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")


class Point(_Snapshot):
    x: float
    y: float


class Pose(_Snapshot):
    x: float
    y: float
    theta: float = Field(description="heading, radians counter-clockwise from +x")


class Reference(_Snapshot):
    """Where the controller is steering."""

    x: float
    y: float
    steps: int = Field(description="look-ahead steps (delta-L)")
    lookahead_m: float
    curvature: float


class ReplanTimes(_Snapshot):
    """Re-solve times of the newest re-solves (ms)."""

    p50: float
    p95: float
    max: float


class Mover(_Snapshot):
    """A moving or new obstacle the live world tracks (world frame)."""

    id: int
    x: float
    y: float
    vx: float = Field(description="velocity, m/s")
    vy: float
    radius_m: float


class LiveStatus(_Snapshot):
    """The live world of one UGV: what the frames show beyond the empty workspace."""

    replans: int = Field(description="fields re-solved on a changed live map")
    replans_per_s: float
    replan_ms: ReplanTimes | None
    replan_method: str | None
    world_lag_s: float = Field(description="how late re-solves land, smoothed")
    blocked_since: float | None = Field(description="when the way was lost (blocked)")
    yield_point: list[float] | None = Field(description="[x, y] where it waits, yielding")
    yielding_to: list[str]
    held_by: list[str] = Field(description="UGVs this frame's command was held for")
    obstacle_cells: int
    blocked_cells: int
    movers: list[Mover]


class UGVStatus(_Snapshot):
    id: str
    marker: int | None = Field(
        None, description="the ArUco marker (DICT_4X4_50) on its top; null: the disc marking"
    )
    connected: bool = Field(description="whether the UGV's command link is up")
    synced: bool = Field(
        True,
        description="whether the UGV acts on commands yet: until it has learned the "
        "server's clock it refuses them, and the server holds it still",
    )
    state: str = Field(description="the navigation state: idle, planning, navigating, ...")
    pose: Pose | None = Field(description="the pose estimated from the camera")
    goal: Point | None
    distance_to_goal_m: float | None
    last_command: CommandMsg | None = Field(description="the newest command, as sent")
    rtt_s: float | None
    loop_delay_s: float | None
    gain: float = Field(description="the gain scheduler's gain on the velocities")
    commands_rejected: int = Field(description="commands the UGV refused (stale, out of order)")
    poses_refused: int = Field(
        0,
        description="detections refused as where the UGV could not have driven "
        "(server.pose_gate: a copy of its marking?)",
    )
    command_age_s: float | None
    camera_latency_s: float | None
    ugv_clock_offset_s: float | None
    estimated_loop_delay_s: float | None
    prediction_error_cm: float | None = Field(
        None,
        description="how far the GSM's pose predictions were from the poses later seen "
        "(smoothed, cm): the trust its gain is scheduled on; null without prediction",
    )
    run_id: int | None
    error: str | None = Field(description="why the UGV is stopped, for a person")
    speed_mps: float | None
    distance_error_m: float | None = Field(description="distance to the ideal path")
    plan_version: int | None = Field(description="changes whenever a new plan lands")
    reference: Reference | None
    true_pose: Pose | None = Field(description="the simulator's true pose, when it is known")
    live: LiveStatus | None = Field(description="the live world; null: a frozen world")


class WorkspaceInfo(_Snapshot):
    version: int = Field(description="changes whenever a new workspace is uploaded")
    width_px: int
    height_px: int
    resolution_m: float
    size_m: list[float] = Field(description="[width, height] in meters")
    uploaded: bool = Field(description="obstacles from an upload, not the camera's frame")
    has_map: bool


class StatusSnapshot(_Snapshot):
    """The whole server, as the telemetry stream sends it."""

    type: Literal["status"] = "status"
    t: float = Field(description="when it was read, on the server's clock")
    workspace: WorkspaceInfo | None
    camera_connected: bool
    ugvs: list[UGVStatus]


class UploadSummary(_Snapshot):
    width_px: int
    height_px: int
    resolution_m: float = Field(description="the side of a pixel, in meters")
    obstacle_fraction: float
    free_fraction: float = Field(description="free after growing obstacles by the robot")


class GoalAccepted(_Snapshot):
    run_id: int
    state: str = Field(description="the navigation state, e.g. navigating")
    goal: Point
    path_length_m: float
    path_points: int


@dataclass(frozen=True)
class UGVView:
    """What a viewer draws of one UGV besides its status: the objects themselves, so
    that a viewer can tell by identity what changed (a new pose estimate, plan or path
    is a new object) without comparing arrays."""

    status: UGVStatus
    pose: PoseEstimate | None
    path: npt.NDArray[np.float64] | None  # the ideal path of its current plan
    plan: Plan | None
    processing_s: float | None  # of its newest command: frame received to sent


@dataclass(frozen=True)
class View:
    """The server as a viewer (the Foxglove publisher) sees it after a frame."""

    status: StatusSnapshot
    obstacles: ObstacleMap | None
    ugvs: tuple[UGVView, ...]
