from __future__ import annotations

import csv
import io
from typing import Annotated, Any, Literal

from fastapi import APIRouter, Path, Response
from fastapi.responses import JSONResponse
from pydantic import BaseModel, ConfigDict, Field

from server.api.deps import RuntimeDep
from server.api.errors import error_responses
from server.errors import NoRun
from server.store import SAMPLE_COLUMNS

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/runs", tags=["runs"])
MCAP_MEDIA_TYPE = "application/x-mcap"  # MCAP has no registered media type
# SQLite's INTEGER is 64-bit: a larger id cannot name a run.
RunId = Annotated[int, Path(ge=1, le=2**63 - 1, description="a run's id", examples=[1])]


# A run's row and its samples are the store's columns, which grow between releases: the
# models are open (extra="allow"), so a column added to the store is passed through, not
# dropped, before it is documented here.
class _Row(BaseModel):
    model_config = ConfigDict(extra="allow")


class RunRow(_Row):
    run_id: int
    ugv_id: str
    goal_x: float | None
    goal_y: float | None
    start_x: float | None
    start_y: float | None
    start_theta: float | None
    started_at: float = Field(description="Unix time, s")
    ended_at: float | None = Field(description="Unix time, s; null while the run goes on")
    end_state: str | None = Field(description="arrived, unreachable, cancelled, ...")
    metrics: dict[str, Any] | None = Field(
        description="the run's end metrics (duration, distance error, ...)"
    )


class RunSummary(RunRow):
    samples: int = Field(description="how many control steps are stored")


class Sample(_Row):
    """One control step (the store's columns)."""

    run_id: int
    t: float
    seq: int | None
    est_x: float | None
    est_y: float | None
    est_theta: float | None
    linear_x: float | None
    angular_z: float | None
    loop_delay_s: float | None
    rtt_s: float | None
    gain: float | None
    true_x: float | None
    true_y: float | None
    true_theta: float | None
    state: str | None
    processing_s: float | None
    camera_latency_s: float | None
    ref_x: float | None = Field(None, description="the reference point steered to, m")
    ref_y: float | None = None


class RunDetail(RunRow):
    samples: list[Sample]


@router.get("", response_model=list[RunSummary], responses=error_responses(503))
def runs(runtime: RuntimeDep) -> list[RunSummary]:
    """Every stored run, newest first, with its sample count and end metrics."""
    return [RunSummary.model_validate(row) for row in runtime.store.runs()]


@router.get(
    "/{run_id}",
    # JSON, CSV or MCAP, so the route answers with the row as it is; the document
    # shows it as a RunDetail (the contract test checks that it is one).
    response_model=None,
    responses={
        200: {
            "description": "The run and its samples (JSON), its samples as CSV, or the "
            "run as an MCAP recording in Foxglove's schemas (docs/foxglove.md)",
            "model": RunDetail,
            "content": {
                "text/csv": {"schema": {"type": "string"}},
                MCAP_MEDIA_TYPE: {"schema": {"type": "string", "format": "binary"}},
            },
        },
        **error_responses(404, 503),
    },
)
def run(run_id: RunId, runtime: RuntimeDep, format: Literal["json", "csv", "mcap"] = "json") -> Any:
    if format == "mcap":
        from server.viz.recording import run_mcap  # the Foxglove SDK, when asked for

        data = run_mcap(runtime.store, run_id)
        if data is None:
            raise NoRun(f"no run {run_id}")
        disposition = f'attachment; filename="run-{run_id}.mcap"'
        return Response(
            data, media_type=MCAP_MEDIA_TYPE, headers={"Content-Disposition": disposition}
        )
    found = runtime.store.run(run_id)
    if found is None:
        raise NoRun(f"no run {run_id}")
    if format == "json":
        return JSONResponse(found)  # the store's row as it is: no copy through a model
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(SAMPLE_COLUMNS))
    writer.writeheader()
    writer.writerows(found["samples"])
    return Response(out.getvalue(), media_type="text/csv")
