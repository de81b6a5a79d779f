from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, HTTPException, Path, Query
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import RuntimeDep
from server.api.errors import error_responses

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/ugvs", tags=["ugvs"])
UGVId = Annotated[
    str, Path(pattern=r"^[A-Za-z0-9_-]{1,32}$", description="a UGV's id", examples=["ugv1"])
]
# A UGV's status is the runtime's dictionary (UGVLink.status), which the dashboard and the
# telemetry stream share and which grows with the runtime: documented as an object rather
# than a model that would drop a field added there.
Status = dict[str, Any]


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


@router.delete("/{ugv_id}/goal", responses=error_responses(404))
def stop(ugv_id: UGVId, runtime: RuntimeDep) -> Status:
    return runtime.cancel(ugv_id)


@router.get("/{ugv_id}", responses=error_responses(404))
def status(ugv_id: UGVId, runtime: RuntimeDep) -> Status:
    return runtime.link(ugv_id).status()


@router.get("/{ugv_id}/plan", responses=error_responses(404))
def plan(
    ugv_id: UGVId,
    runtime: RuntimeDep,
    step: Annotated[int, Query(ge=4, le=64, description="arrow spacing, px")] = 12,
) -> Plan:
    """The current plan: its ideal path (meters) and, for a harmonic field, the guidance
    direction at every ``step``-th cell (the paper's Fig. 5 arrows) as (x, y, dx, dy)."""
    link = runtime.link(ugv_id)
    path = link.reference_path()
    plan_ = link.navigator.plan
    if path is None or plan_ is None or runtime.geometry is None:
        raise HTTPException(404, f"UGV {ugv_id!r} has no plan: set a goal first")
    arrows: list[list[float]] = []
    field = getattr(plan_, "field", None)
    if field is not None:
        geo = runtime.geometry
        directions = field.directions
        for r in range(step // 2, geo.height, step):
            for c in range(step // 2, geo.width, step):
                dr, dc = directions[r, c]
                if dr or dc:
                    x, y = geo.pixel_to_world(r, c)
                    arrows.append(
                        [round(x, 3), round(y, 3), round(float(dc), 3), round(float(-dr), 3)]
                    )
    gx, gy = plan_.goal_xy
    return Plan(
        version=link.plan_version,
        planner=type(plan_).__name__,
        goal=Point(x=gx, y=gy),
        path=[[round(float(x), 4), round(float(y), 4)] for x, y in path],
        arrows=arrows,
    )
