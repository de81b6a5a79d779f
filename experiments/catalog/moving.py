"""``moving`` (beyond the paper, which assumes stationary obstacles): a live world.

Three kinds of scene, each at 0.1, 0.6 and 1.2 s of added loop delay:

* a disc (a person, r = 0.18 m) crossing the UGV's way at 0.25, 0.5 and 1.0 m/s, timed
  to meet it;
* a door that slides shut across the only gap in a wall for 10 s, then opens again;
* an oncoming person in a 1.2 m corridor.

Each runs live (obstacles from every frame, replanning within the frame) and as the
baseline, today's static map (the empty workspace's obstacles only), which drives into
what moves. At-fault collisions (the UGV moving toward the contact) are told apart from
being struck (a mover walking into a UGV that stood or drew away).
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from experiments.catalog.common import (
    Experiment,
    Row,
    col,
    count_true,
    fmt,
    group,
    is_true,
    mean_sd,
    seeds_of,
)
from experiments.plots import errorbar_plot
from experiments.runner import RunSpec

DELAYS = (0.1, 0.6, 1.2)
CROSSING_SPEEDS = (0.25, 0.5, 1.0)
SAFE_SPEED_MPS = 0.5  # the target: no at-fault collision with movers up to this speed
ONCOMING_SPEED_MPS = 0.4
# When the UGV, on the static map, reaches the middle of the room (x = 2 m) at each
# delay (seeds 0 and 1 agree within 0.1 s): a crossing mover is timed to be there then,
# so that the baseline meets it. Measured with the harness, movers removed, with the
# server's default loop. Before the predicted loop had its own gain schedule (issue 15)
# it was 5.65, 8.45 and 11.6 s; now a slow link barely delays it.
MEET_S = {0.1: 5.65, 0.6: 5.9, 1.2: 6.13}
UGV = "ugv1"


def crossing(speed: float, meet_s: float = 6.0) -> dict[str, Any]:
    """A person crossing the room's middle at ``speed``, reaching the UGV's straight way
    (y = 1.5 m, at x = 2.0 m) at ``meet_s``, when the UGV would be there."""
    top, bottom, way = 3.4, -0.4, 1.5
    t_in, t_out = meet_s - (top - way) / speed, meet_s + (way - bottom) / speed
    if t_in > 0:
        path = [[0.0, 2.0, top], [t_in, 2.0, top], [t_out, 2.0, bottom]]
    else:  # already in the room at the start
        path = [[0.0, 2.0, way + meet_s * speed], [t_out, 2.0, bottom]]
    return {
        "name": f"crossing-{speed:g}",
        "obstacles": [{"box": [1.0, 2.6, 0.4, 0.3]}, {"disc": [3.0, 0.5, 0.2]}],
        "movers": [{"disc": 0.18, "path": path}],
        "ugvs": [{"id": UGV, "start": [0.4, 1.5, 0.0], "goal": [3.6, 1.5]}],
    }


def door() -> dict[str, Any]:
    """A wall across the room with one gap; a door slides across it at t = 3-4 s and
    back at 14-15 s (closed for 10 s)."""
    return {
        "name": "door",
        "obstacles": [{"box": [2.0, 0.6, 0.12, 1.2]}, {"box": [2.0, 2.45, 0.12, 1.1]}],
        "movers": [
            {
                "box": [0.12, 0.8],
                "path": [[0, 2.0, 2.45], [3, 2.0, 2.45], [4, 2.0, 1.55], [14, 2.0, 1.55],
                         [15, 2.0, 2.45]],
            }
        ],
        "ugvs": [{"id": UGV, "start": [0.5, 1.5, 0.0], "goal": [3.5, 1.5]}],
    }  # fmt: skip


def oncoming() -> dict[str, Any]:
    """A 1.2 m corridor (walls at y = 0.9 and 2.1 m); a person walks its length toward
    the UGV, a little off its middle."""
    speed, y = ONCOMING_SPEED_MPS, 1.6
    return {
        "name": "oncoming",
        "obstacles": [{"box": [2.0, 0.85, 3.0, 0.1]}, {"box": [2.0, 2.15, 3.0, 0.1]}],
        "movers": [{"disc": 0.18, "path": [[0, 4.2, y], [4.6 / speed, -0.4, y]]}],
        "ugvs": [{"id": UGV, "start": [0.3, 1.5, 0.0], "goal": [3.7, 1.5]}],
    }


def cases(delay_s: float = 0.1) -> dict[str, tuple[dict[str, Any], float]]:
    """Each case's scenario at this delay, and the speed of its mover (m/s)."""
    meet = MEET_S.get(delay_s, MEET_S[0.1])
    out: dict[str, tuple[dict[str, Any], float]] = {
        f"crossing-{v:g}": (crossing(v, meet), v) for v in CROSSING_SPEEDS
    }
    out["door"] = (door(), 0.9)
    out["oncoming"] = (oncoming(), ONCOMING_SPEED_MPS)
    return out


def moving_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    chosen = ["crossing-0.5"] if reduced else list(cases())
    delays = (0.6,) if reduced else DELAYS
    specs = []
    for name in chosen:
        for delay in delays:
            scenario, speed = cases(delay)[name]
            for seed in seeds_of(seeds):
                for live in (True, False):
                    specs.append(
                        RunSpec(
                            "moving",
                            name,
                            delay_s=delay,
                            seed=seed,
                            gsm="gsm+predict",  # the server's default loop
                            max_time_s=90.0,
                            scenario=scenario,
                            live=live,
                            extra={"case": name, "mover_speed": speed},
                        )
                    )
    return specs


def moving_report(rows: list[Row], out: Path) -> str:
    lines = [
        "| case | delay (s) | map | arrived | at-fault collisions | struck | min clearance (cm) "
        "| blocked (s) | time (s) | replans | re-solve p95 (ms) |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for (case, delay, live), rs in group(rows, "case", "delay_s", "live").items():
        n = len(rs)
        p95 = [float(r["replan_p95_ms"]) for r in rs if str(r["replan_p95_ms"]) not in ("", "None")]
        lines.append(
            f"| {case} | {delay} | {'live' if is_true(live) else 'static'} "
            f"| {count_true(rs, 'arrived')}/{n} | {count_true(rs, 'collided')}/{n} "
            f"| {count_true(rs, 'struck')}/{n} | {fmt(col(rs, 'min_clearance_cm'), 1)} "
            f"| {fmt(col(rs, 'blocked_s'), 1)} | {fmt(col(rs, 'time_s'), 1)} "
            f"| {fmt(col(rs, 'replans'), 0)} | {fmt(p95, 1) if p95 else '-'} |"
        )
    live_rows = [r for r in rows if is_true(r["live"])]
    static_rows = [r for r in rows if not is_true(r["live"])]
    slow = [r for r in live_rows if float(r["mover_speed"]) <= SAFE_SPEED_MPS]
    fast = [r for r in live_rows if float(r["mover_speed"]) > SAFE_SPEED_MPS]
    at_fault_slow = count_true(slow, "collided")
    arrived = count_true(live_rows, "arrived")
    notes = [
        "- Paper: none to compare with; it assumes stationary obstacles and leaves moving "
        "ones as future work.",
        "- Ours: the live world (obstacles from every frame, movers inflated by the delay, "
        "the field re-solved after each command) against the static map, below.",
        f"- Target: no at-fault collision with movers up to {SAFE_SPEED_MPS} m/s at every "
        f"delay. Live: {at_fault_slow} in {len(slow)} runs"
        + (" (met)." if at_fault_slow == 0 else " (NOT met)."),
        f"- Target: every run whose goal is reachable in the end arrives (all are). Live: "
        f"{arrived}/{len(live_rows)} arrived" + (" (met)." if arrived == len(live_rows) else "."),
        f"- Faster movers (the door at 0.9 m/s, crossing at 1.0 m/s), as they are: "
        f"{count_true(fast, 'collided')} at-fault collisions and {count_true(fast, 'struck')} "
        f"struck in {len(fast)} live runs.",
        f"- Baseline, the static map (today's behaviour before the live world): "
        f"{count_true(static_rows, 'collided')} at-fault collisions in {len(static_rows)} runs, "
        f"{count_true(static_rows, 'arrived')} arrived.",
        "- A live UGV that finds no way stops and waits (blocked) until one opens; "
        "'struck' counts a mover that walks into a UGV that stood still or drew away (the "
        "simulated movers do not avoid anyone).",
    ]
    _plots(rows, out)
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n"


def _plots(rows: list[Row], out: Path) -> None:
    delays = sorted({float(r["delay_s"]) for r in rows})
    clearance: dict[str, tuple[list[float], list[float]]] = {}
    faults: dict[str, tuple[list[float], list[float]]] = {}
    for live in (True, False):
        tag = "live" if live else "static"
        picked = [r for r in rows if is_true(r["live"]) == live]
        for case in sorted({str(r["case"]) for r in picked}):
            stats = [
                mean_sd(
                    col(
                        [r for r in picked if r["case"] == case and float(r["delay_s"]) == d],
                        "min_clearance_cm",
                    )
                )
                for d in delays
            ]
            if live:
                clearance[case] = ([m for m, _ in stats], [s for _, s in stats])
        rates = []
        for d in delays:
            at = [r for r in picked if float(r["delay_s"]) == d]
            rates.append(100.0 * count_true(at, "collided") / max(len(at), 1))
        faults[tag] = (rates, [0.0] * len(rates))
    errorbar_plot(
        out / "min_clearance.png",
        delays,
        clearance,
        "total added loop delay (s)",
        "min clearance (cm)",
        "live world: closest approach to any obstacle or mover",
    )
    errorbar_plot(
        out / "collisions.png",
        delays,
        faults,
        "total added loop delay (s)",
        "runs with an at-fault collision (%)",
        "moving obstacles: live map vs static map",
    )


EXPERIMENT = Experiment(
    "moving",
    "future work of III",
    "movers crossing, a closing door and an oncoming person",
    moving_specs,
    moving_report,
)
