from __future__ import annotations

from collections.abc import Callable
from typing import Annotated, Any

from fastapi import APIRouter, Path, Query
from pydantic import BaseModel, ConfigDict, Field

from server.api.arrows import DEFAULT_STEP, field_arrows
from server.api.deps import RuntimeDep
from server.api.errors import error_responses
from server.errors import NoPlan
from server.settings import ServerSettings
from server.status import GoalAccepted, Point, UGVStatus
from server.vision.obstacles import goal_clearance_m
from shared.ids import UGV_ID_PATTERN, UGV_ID_RULE

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/ugvs", tags=["ugvs"])
UGVId = Annotated[str, Path(pattern=UGV_ID_PATTERN, description=UGV_ID_RULE, examples=["ugv1"])]


class GoalIn(BaseModel):
    """A goal in world meters (origin bottom-left, x right, y up)."""

    # strict: "1.5" or true is a mistake in the client, not a coordinate
    model_config = ConfigDict(extra="forbid", strict=True)

    # The model only keeps absurd numbers out: the document states where a goal can be
    # (goal_document), from the server's settings, and the planner refuses the rest with
    # a reason a person can act on (goal_out_of_bounds, goal_occupied).
    x: float = Field(allow_inf_nan=False, ge=-1e4, le=1e4)
    y: float = Field(allow_inf_nan=False, ge=-1e4, le=1e4)


def goal_document(settings: ServerSettings) -> Callable[[dict[str, Any]], None]:
    """States in the OpenAPI document where a goal can be: the map (its extent is a
    setting, so it is known when the app is made) less the band along its edge where
    the UGV's centre cannot be, since the edge is a wall to the planner. A goal there is
    refused as goal_occupied, one beyond the edge as goal_out_of_bounds (both 422)."""
    c = goal_clearance_m()
    extent = {
        "x": (settings.workspace_width_m, "width", "WIDTH"),
        "y": (settings.workspace_height_m, "height", "HEIGHT"),
    }

    def edit(document: dict[str, Any]) -> None:
        properties = document["components"]["schemas"]["GoalIn"]["properties"]
        for axis, (size, side, name) in extent.items():
            properties[axis].update(
                minimum=c,
                maximum=size - c,
                description=f"meters, on the map (0 to its {side}, "
                f"ISPACE_SERVER_WORKSPACE_{name}_M) and at least {c:g} m from its edge: "
                "the UGV's centre keeps its radius and a margin from the edge, a wall to "
                "the planner, as from any obstacle",
            )

    return edit


class Plan(BaseModel):
    version: int
    planner: str = Field(description="the planner's class, e.g. HarmonicPlan")
    goal: Point
    path: list[list[float]] = Field(description="the ideal path, [x, y] in meters")
    arrows: list[list[float]] = Field(
        description="the field's direction every `step` cells, [x, y, dx, dy]"
    )


@router.post(
    "/{ugv_id}/goal",
    status_code=202,
    response_model=GoalAccepted,
    responses=error_responses(400, 404, 409, 422, 429, 500, 503),
)
async def set_goal(ugv_id: UGVId, goal: GoalIn, runtime: RuntimeDep) -> GoalAccepted:
    """Plan to the goal and start navigating: 409 if unreachable (or the UGV is not seen
    yet), 422 if off the map or inside an obstacle, 404 for a UGV that never connected,
    429 (with Retry-After) past the UGV's goal rate (a burst, then a steady rate)."""
    runtime.link(ugv_id)  # 404 first: only a UGV that connected has a bucket
    runtime.goal_rate.take(ugv_id)
    return await runtime.set_goal(ugv_id, (goal.x, goal.y))


@router.delete("/{ugv_id}/goal", response_model=UGVStatus, responses=error_responses(404))
def stop(ugv_id: UGVId, runtime: RuntimeDep) -> UGVStatus:
    """Cancel the goal: the UGV stops. The UGV's status after it."""
    return runtime.cancel(ugv_id)


class UGVList(BaseModel):
    ugvs: list[UGVStatus] = Field(description="every UGV the server follows, by priority")


@router.get("", response_model=UGVList)
def list_ugvs(runtime: RuntimeDep) -> UGVList:
    """Every UGV the server follows, with its state: first the highest priority (the
    lowest id in natural order, which the others yield to; see docs/fleet.md)."""
    return UGVList(ugvs=runtime.ugv_statuses())


@router.get("/{ugv_id}", response_model=UGVStatus, responses=error_responses(404))
def status(ugv_id: UGVId, runtime: RuntimeDep) -> UGVStatus:
    """The UGV's newest status snapshot (built once per frame, or when a plan lands)."""
    return runtime.ugv_status(ugv_id)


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
