from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from pydantic import BaseModel, ConfigDict, Field

from server.api.arrows import DEFAULT_STEP, field_arrows
from server.api.deps import RuntimeDep
from server.api.errors import error_responses
from server.errors import NoPlan
from server.fleet import priority_key
from shared.ids import UGV_ID_PATTERN, UGV_ID_RULE

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/ugvs", tags=["ugvs"])
UGVId = Annotated[str, Path(pattern=UGV_ID_PATTERN, description=UGV_ID_RULE, examples=["ugv1"])]


class GoalIn(BaseModel):
    """A goal in world meters (origin bottom-left, x right, y up)."""

    # strict: "1.5" or true is a mistake in the client, not a coordinate
    model_config = ConfigDict(extra="forbid", strict=True)

    x: float = Field(allow_inf_nan=False, ge=-1e4, le=1e4)
    y: float = Field(allow_inf_nan=False, ge=-1e4, le=1e4)


class Point(BaseModel):
    x: float
    y: float


class GoalAccepted(BaseModel):
    run_id: int
    state: str = Field(description="the navigation state, e.g. navigating")
    goal: Point
    path_length_m: float
    path_points: int


class Plan(BaseModel):
    version: int
    planner: str = Field(description="the planner's class, e.g. HarmonicPlan")
    goal: Point
    path: list[list[float]] = Field(description="the ideal path, [x, y] in meters")
    arrows: list[list[float]] = Field(
        description="the field's direction every `step` cells, [x, y, dx, dy]"
    )


# A UGV's status is the runtime's dictionary (UGVLink.status), which the dashboard and the
# telemetry stream share and which grows with the runtime. The models below document
# it; they are open (extra="allow"), so that a field added there is passed through, not
# dropped, before it is documented here.
class _Open(BaseModel):
    model_config = ConfigDict(extra="allow")


class Pose(_Open):
    x: float
    y: float
    theta: float = Field(description="heading, radians counter-clockwise from +x")


class OpenPoint(_Open):
    x: float
    y: float


class Reference(_Open):
    """Where the controller is steering."""

    x: float
    y: float
    steps: int = Field(description="look-ahead steps (delta-L)")
    lookahead_m: float
    curvature: float


class UGVStatus(_Open):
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
    goal: OpenPoint | None
    distance_to_goal_m: float | None
    last_command: dict[str, Any] | None = Field(description="the newest command, as sent")
    rtt_s: float | None
    loop_delay_s: float | None
    gain: float = Field(description="the gain scheduler's gain on the velocities")
    commands_rejected: int = Field(description="commands the UGV refused (stale, out of order)")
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
    plan_version: int | None
    reference: Reference | None
    true_pose: Pose | None = Field(description="the simulator's true pose, when it is known")


Status = dict[str, Any]


@router.post(
    "/{ugv_id}/goal",
    status_code=202,
    response_model=GoalAccepted,
    responses=error_responses(400, 404, 409, 422, 500, 503),
)
async def set_goal(ugv_id: UGVId, goal: GoalIn, runtime: RuntimeDep) -> dict[str, Any]:
    """Plan to the goal and start navigating: 409 if unreachable (or the UGV is not seen
    yet), 422 if off the map or inside an obstacle, 404 for a UGV that never connected."""
    return await runtime.set_goal(ugv_id, (goal.x, goal.y))


@router.delete("/{ugv_id}/goal", response_model=UGVStatus, responses=error_responses(404))
def stop(ugv_id: UGVId, runtime: RuntimeDep) -> Status:
    """Cancel the goal: the UGV stops. The UGV's status after it."""
    return runtime.cancel(ugv_id)


class UGVList(BaseModel):
    ugvs: list[UGVStatus] = Field(description="every UGV the server follows, by priority")


@router.get("", response_model=UGVList)
def list_ugvs(runtime: RuntimeDep) -> dict[str, Any]:
    """Every UGV the server follows, with its state: first the highest priority (the
    lowest id in natural order, which the others yield to; see docs/fleet.md)."""
    links = sorted(runtime.ugvs.values(), key=lambda lk: priority_key(lk.ugv_id))
    return {"ugvs": [link.status() for link in links]}


@router.get("/{ugv_id}", response_model=UGVStatus, responses=error_responses(404))
def status(ugv_id: UGVId, runtime: RuntimeDep) -> Status:
    return runtime.link(ugv_id).status()


@router.get("/{ugv_id}/plan", responses=error_responses(404))
def plan(
    ugv_id: UGVId,
    runtime: RuntimeDep,
    step: Annotated[int, Query(ge=4, le=64, description="arrow spacing, px")] = DEFAULT_STEP,
) -> Plan:
    """The current plan: its ideal path (meters) and, for a harmonic field, the guidance
    direction at every ``step``-th cell (the paper's Fig. 5 arrows) as (x, y, dx, dy)."""
    link = runtime.link(ugv_id)
    path = link.reference_path()
    plan_ = link.navigator.plan
    geo = runtime.geometry
    if path is None or plan_ is None or geo is None:
        raise NoPlan(f"UGV {ugv_id!r} has no plan: set a goal first")
    arrows = []
    for a in field_arrows(plan_, step):
        x, y = geo.pixel_to_world(a.row, a.col)
        # rows grow downward, y grows upward
        arrows.append([round(x, 3), round(y, 3), round(a.dcol, 3), round(-a.drow, 3)])
    gx, gy = plan_.goal_xy
    return Plan(
        version=link.plan_version,
        planner=type(plan_).__name__,
        goal=Point(x=gx, y=gy),
        path=[[round(float(x), 4), round(float(y), 4)] for x, y in path],
        arrows=arrows,
    )
