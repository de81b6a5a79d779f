"""A stored run as an MCAP recording, in the schemas and on the topics of the live
Foxglove view (:mod:`server.viz.messages`), so that a layout made live opens it too.

Each message's log time is its sample's time (Unix s as ns): the command's, for what a
control step estimated, sent and later learned (truth, delays); the run's start for
its map and ideal path; the capture for a recorded frame. A shell: it reads the run
store and writes through the SDK's MCAP writer.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from typing import Any, BinaryIO

import foxglove

from server.store import MAP, PLAN, RunStore, unpack_map, unpack_path
from server.viz import messages as fm
from server.viz.channels import Topics

RUN_TOPIC = "/run"
RUN_SCHEMA: dict[str, Any] = {
    "title": "ispace.Run",
    "description": "The run's row in the run store (GET /api/runs/ID without its samples)",
    "type": "object",
    "properties": {
        "run_id": {"type": "integer"},
        "ugv_id": {"type": "string"},
        "goal_x": {"type": ["number", "null"]},
        "goal_y": {"type": ["number", "null"]},
        "started_at": {"type": "number"},
        "ended_at": {"type": ["number", "null"]},
        "end_state": {"type": ["string", "null"]},
        "metrics": {"type": ["object", "null"]},
    },
}


def write_run(
    run: dict[str, Any],
    data: dict[str, tuple[float, bytes]],
    frames: Sequence[tuple[float, bytes]],
    out: BinaryIO,
) -> None:
    """Write ``run`` (the store's row with its ``samples``), its run data (PLAN, MAP)
    and recorded ``frames`` to ``out`` as MCAP, in time order."""
    context = foxglove.Context()  # its own: a live server's channels stay out of it
    writer = foxglove.open_mcap(out, context=context)
    topics = Topics(context)
    try:
        _write(topics, run, data, frames)
        row = {k: v for k, v in run.items() if k != "samples"}
        writer.write_metadata(
            "ispace.run", {k: "" if v is None else str(v) for k, v in row.items()}
        )
    finally:
        topics.close()
        writer.close()


def _write(
    topics: Topics,
    run: dict[str, Any],
    data: dict[str, tuple[float, bytes]],
    frames: Sequence[tuple[float, bytes]],
) -> None:
    ugv, started = str(run["ugv_id"]), float(run["started_at"])
    goal = None if run.get("goal_x") is None else (float(run["goal_x"]), float(run["goal_y"]))
    row = {k: v for k, v in run.items() if k != "samples"}
    topics.log_json(RUN_TOPIC, RUN_SCHEMA, row, started)
    if MAP in data:
        t, packed = data[MAP]
        obstacles, free, resolution_m = unpack_map(packed)
        topics.log(fm.MAP_TOPIC, fm.map_grid(obstacles, free, resolution_m, t), t)
    if PLAN in data:
        t, packed = data[PLAN]
        topics.log(fm.ugv_topic(ugv, fm.IDEAL_PATH), fm.ideal_path(unpack_path(packed), t), t)
    # Samples and frames, merged by time (each list is in time order already).
    events: list[tuple[float, int, Any]] = [(float(s["t"]), 1, s) for s in run["samples"]]
    events += [(t, 0, jpeg) for t, jpeg in frames]
    events.sort(key=lambda e: (e[0], e[1]))
    for t, kind, item in events:
        if kind == 0:
            topics.log(fm.CAMERA_TOPIC, fm.compressed_image(item, t), t)
        else:
            _sample(topics, ugv, goal, item, t)


def _sample(
    topics: Topics,
    ugv: str,
    goal: tuple[float, float] | None,
    s: dict[str, Any],
    t: float,
) -> None:
    """One control step: its estimate and truth (poses and transforms), its command,
    its delays and where it steered."""
    for name, frame, keys in (
        (fm.POSE, fm.ugv_frame(ugv), ("est_x", "est_y", "est_theta")),
        (fm.TRUE_POSE, fm.truth_frame(ugv), ("true_x", "true_y", "true_theta")),
    ):
        x, y, theta = (s.get(k) for k in keys)
        if x is None or y is None or theta is None:
            continue
        topics.log(fm.ugv_topic(ugv, name), fm.pose_in_frame(x, y, theta, t), t)
        topics.log(fm.TF_TOPIC, fm.frame_transform(frame, x, y, theta, t), t)
    command = fm.command_json(
        int(s["seq"]), float(s["linear_x"]), float(s["angular_z"]), float(s["gain"]), t_sent=t
    )
    topics.log_json(fm.ugv_topic(ugv, fm.COMMAND), fm.COMMAND_SCHEMA, command, t)
    delays = fm.delays_json(
        s.get("loop_delay_s"),
        s.get("rtt_s"),
        s.get("camera_latency_s"),
        s.get("processing_s"),
        s.get("state"),
    )
    topics.log_json(fm.ugv_topic(ugv, fm.DELAYS), fm.DELAYS_SCHEMA, delays, t)
    ref_x, ref_y = s.get("ref_x"), s.get("ref_y")
    reference = None if ref_x is None or ref_y is None else (float(ref_x), float(ref_y))
    topics.log(fm.ugv_topic(ugv, fm.REFERENCE), fm.reference_scene(ugv, reference, goal, t), t)


def run_mcap(store: RunStore, run_id: int) -> bytes | None:
    """The stored run ``run_id`` as MCAP bytes; None if there is no such run."""
    run = store.run(run_id)
    if run is None:
        return None
    # The run's span: from its start to its end, and over all its samples whatever
    # the clocks said (a frame is the run's if it falls within).
    samples = run["samples"]
    times = [run["started_at"], run.get("ended_at")]
    times += [samples[0]["t"], samples[-1]["t"]] if samples else []
    t0 = min(float(t) for t in times if t is not None)
    t1 = max(float(t) for t in times if t is not None)
    out = io.BytesIO()
    write_run(run, store.run_data(run_id), store.frames(t0, t1), out)
    return out.getvalue()
