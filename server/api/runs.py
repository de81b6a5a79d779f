from __future__ import annotations

import csv
import io
from typing import Any, Literal

from fastapi import APIRouter, HTTPException, Response

from server.api.deps import RuntimeDep
from server.store import SAMPLE_COLUMNS

router = APIRouter(prefix="/api/runs", tags=["runs"])


@router.get("")
def runs(runtime: RuntimeDep) -> list[dict[str, Any]]:
    return runtime.store.runs()


@router.get("/{run_id}", response_model=None)
def run(run_id: int, runtime: RuntimeDep, format: Literal["json", "csv"] = "json") -> Any:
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
