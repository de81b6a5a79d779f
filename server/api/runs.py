from __future__ import annotations

import csv
import io
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Response

from server.api.deps import RuntimeDep
from server.api.errors import error_responses
from server.store import SAMPLE_COLUMNS

# Under /api: the token dependency is the parent router's (server.app).
router = APIRouter(prefix="/runs", tags=["runs"])
# SQLite's INTEGER is 64-bit: a larger id cannot name a run.
RunId = Annotated[int, Path(ge=1, le=2**63 - 1, description="a run's id", examples=[1])]
# A run's row and its samples are the store's columns, which grow between releases: the
# document promises an object, and the routes pass the rows through as they are.
RUN_JSON = {"schema": {"type": "object", "additionalProperties": True}}


@router.get("", responses=error_responses(503))
def runs(runtime: RuntimeDep) -> list[dict[str, Any]]:
    """Every stored run, newest first, with its sample count and end metrics."""
    return runtime.store.runs()


@router.get(
    "/{run_id}",
    response_model=None,
    responses={
        200: {
            "description": "The run and its samples (JSON), or its samples as CSV",
            "content": {
                "application/json": RUN_JSON,
                "text/csv": {"schema": {"type": "string"}},
            },
        },
        **error_responses(404, 503),
    },
)
def run(run_id: RunId, runtime: RuntimeDep, format: Literal["json", "csv"] = "json") -> Any:
    found = runtime.store.run(run_id)
    if found is None:
        raise HTTPException(404, f"no run {run_id}")
    if format == "json":
        return found
    out = io.StringIO()
    writer = csv.DictWriter(out, fieldnames=list(SAMPLE_COLUMNS))
    writer.writeheader()
    writer.writerows(found["samples"])
    return Response(out.getvalue(), media_type="text/csv")
