"""Sample records for store tests: every field, with the few a test cares about set."""

from __future__ import annotations

from typing import Any

from server.actions import SampleRecord


def record(run_id: int, t: float, **values: Any) -> SampleRecord:
    fields: dict[str, Any] = {
        "seq": 0, "t_capture": t, "est_x": None, "est_y": None, "est_theta": None,
        "linear_x": 0.0, "angular_z": 0.0, "gain": 1.0, "state": "navigating",
        "camera_latency_s": None,
    }  # fmt: skip
    return SampleRecord(run_id=run_id, t=t, **{**fields, **values})
