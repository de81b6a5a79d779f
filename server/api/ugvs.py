from __future__ import annotations

from typing import Annotated, Any

from fastapi import APIRouter, Path
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import AuthDep, RuntimeDep

router = APIRouter(prefix="/api/ugvs", tags=["ugvs"])
UGVId = Annotated[str, Path(pattern=r"^[A-Za-z0-9_-]{1,32}$")]


class GoalIn(BaseModel):
    """A goal in world meters (origin bottom-left, x right, y up)."""

    model_config = ConfigDict(extra="forbid")

    x: float = Field(allow_inf_nan=False)
    y: float = Field(allow_inf_nan=False)


@router.post("/{ugv_id}/goal", status_code=202, dependencies=[AuthDep])
async def set_goal(ugv_id: UGVId, goal: GoalIn, runtime: RuntimeDep) -> dict[str, Any]:
    """Plan to the goal and start navigating: 409 if unreachable, 422 if off the map or
    inside an obstacle."""
    return await runtime.set_goal(ugv_id, (goal.x, goal.y))


@router.delete("/{ugv_id}/goal", dependencies=[AuthDep])
def stop(ugv_id: UGVId, runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.cancel(ugv_id)


@router.get("/{ugv_id}")
def status(ugv_id: UGVId, runtime: RuntimeDep) -> dict[str, Any]:
    return runtime.link(ugv_id).status()
