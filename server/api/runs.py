from __future__ import annotations

import csv
import io
from typing import Annotated, Any, Literal

from fastapi import APIRouter, HTTPException, Path, Response

from server.api.deps import RuntimeDep
from server.store import SAMPLE_COLUMNS

router = APIRouter(prefix="/api/runs", tags=["runs"])
# SQLite's INTEGER is 64-bit: a larger id cannot name a run.
RunId = Annotated[int, Path(ge=1, le=2**63 - 1, description="a run's id")]


@router.get("")
def runs(runtime: RuntimeDep) -> list[dict[str, Any]]:
    return runtime.store.runs()


@router.get("/{run_id}", response_model=None)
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
