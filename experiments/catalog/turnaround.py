"""``turnaround`` (paper Fig. 14): start facing away at 225 deg under 1.1 s of delay."""

from __future__ import annotations

import math
from pathlib import Path

from camera_sim.scenes import scene_by_name
from experiments.catalog.common import (
    MAIN_SCENE,
    Experiment,
    Row,
    all_true,
    any_true,
    seeds_of,
)
from experiments.harness import run
from experiments.plots import turnaround_plot
from experiments.run_types import RunConfig
from experiments.runner import RunSpec
from server.control.quadratic import QuadraticParams

TURN_START = (0.60, 1.50, math.radians(225.0))
TURN_GOAL = (3.70, 2.00)


def turnaround_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    return [
        RunSpec(
            "turnaround",
            MAIN_SCENE,
            delay_s=1.1,
            start=TURN_START,
            goal=TURN_GOAL,
            d_max_m=0.4,
            seed=s,
        )
        for s in seeds_of(seeds)
    ]


def turnaround_report(rows: list[Row], out: Path) -> str:
    # The rows carry no trajectory: seed 0 is run again for the picture and the count
    # of control steps driven in reverse.
    scene = scene_by_name(MAIN_SCENE)
    result = run(
        RunConfig(
            scene,
            start=TURN_START,
            goal_xy=TURN_GOAL,
            delay_s=1.1,
            controller=QuadraticParams(d_max_m=0.4),
            seed=0,
        )
    )
    reverse = [s for s in result.samples if s.linear_x < -1e-3]
    turnaround_plot(out / "turnaround.png", scene, result, TURN_START, len(reverse))
    ok = all_true(rows, "arrived") and not any_true(rows, "collided")
    lines = [
        "| seed | arrived | collided | time (s) | max error (cm) | min clearance (cm) |",
        "|---:|---|---|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['arrived']} | {r['collided']} | {float(r['time_s']):.1f} | "
            f"{float(r['err_max_cm']):.2f} | {float(r['min_clearance_cm']):.1f} |"
        )
    notes = [
        "- Paper (Fig. 14): starting at 225 deg with 1.1 s delay and a 0.4 m look-ahead, the "
        "UGV reverses, turns and reaches the goal without hitting an obstacle.",
        "- Ours: "
        + ("every run reaches the goal without collision" if ok else "not every run succeeds")
        + f"; the shown run spends {len(reverse)} control steps in reverse before it heads off.",
    ]
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![turnaround](turnaround.png)\n"


EXPERIMENT = Experiment(
    "turnaround",
    "Fig. 14",
    "start at 225 deg, 1.1 s delay",
    turnaround_specs,
    turnaround_report,
)
