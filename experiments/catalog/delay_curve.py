"""``delay-curve`` (beyond the paper): where each arm collapses as the round trip grows.

The round trip (the loop delay from a frame's capture to its command acting) is swept
over 0-2.5 s, with the four arms (no GSM, GSM, prediction, GSM + prediction) and three
link cases: the delay on the camera link only, on the command link only (each way, as
netem on that link delays commands and acknowledgements alike), and split evenly. Each
point reports completion, time, mean and max error and collisions over the seeds and
the built-in scenes that have a way to their goal and no movers.

On the command link only, the UGV's age bound on a command is the link's whole round
trip (no two-way exchange tells a slow link from a clock offset, ``ugv_client.intake``),
twice the one-way delay: past ``MAX_COMMAND_AGE_S`` the UGV would refuse every command
and stand. The limit is set to admit the curve's 2.5 s with its jitter.
"""

from __future__ import annotations

from pathlib import Path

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
from experiments.plots import Series, delay_curve_plot
from experiments.run_types import LINK_CASES
from experiments.runner import RunSpec
from ugv_client.intake import MAX_COMMAND_AGE_S

ROUND_TRIPS = (0.0, 0.3, 0.6, 0.9, 1.2, 1.5, 2.0, 2.5)
ARMS = {"off": "no GSM", "gsm": "GSM", "predict": "prediction", "gsm+predict": "GSM + prediction"}
CURVE_SCENES = ("several-boxes", "mixed-shapes", "few-large", "cluttered-room", "corridor")
LINK_NAMES = {"camera": "camera link only", "command": "command link only", "split": "split evenly"}
JITTER_FRACTION = 0.1


def curve_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    rtts = (0.6, 2.0) if reduced else ROUND_TRIPS
    links = ("split",) if reduced else LINK_CASES
    scenes = CURVE_SCENES[:1] if reduced else CURVE_SCENES
    arms = ("predict", "gsm+predict") if reduced else tuple(ARMS)  # reduced: the fast ones
    return [
        RunSpec("delay-curve", scene, delay_s=d, jitter_s=JITTER_FRACTION * d, gsm=arm,
                seed=s, link=link, max_time_s=300.0)
        for link in links for arm in arms for d in rtts for scene in scenes
        for s in seeds_of(seeds)
    ]  # fmt: skip


def _completion(rows: list[Row]) -> float:
    return 100.0 * count_true(rows, "arrived") / len(rows) if rows else float("nan")


def curve_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "link", "gsm", "delay_s")
    rtts = sorted({float(r["delay_s"]) for r in rows})
    links = [link for link in LINK_CASES if any(r["link"] == link for r in rows)]

    def cell(link: str, arm: str, d: float) -> list[Row]:
        return by.get((link, arm, d), by.get((link, arm, str(d)), []))

    panels: list[tuple[str, Series, Series]] = []
    for link in links:
        completion: Series = {}
        error: Series = {}
        for arm, label in ARMS.items():
            cells = [cell(link, arm, d) for d in rtts]
            if not any(cells):
                continue
            completion[label] = ([_completion(c) for c in cells], [0.0] * len(cells))
            arrived = [[r for r in c if is_true(r["arrived"])] for c in cells]
            stats = [mean_sd(col(a, "err_max_cm")) for a in arrived]
            error[label] = ([s[0] for s in stats], [s[1] for s in stats])
        panels.append((LINK_NAMES[link], completion, error))
    delay_curve_plot(out / "delay_curve.png", rtts, panels)
    lines = [
        "| link | round trip (s) | arm | completion | time (s) | mean error (cm) | "
        "max error (cm) | collisions | mean gain |",
        "|---|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for link in links:
        for d in rtts:
            for arm, label in ARMS.items():
                r = cell(link, arm, d)
                if not r:
                    continue
                done = [x for x in r if is_true(x["arrived"])]
                lines.append(
                    f"| {LINK_NAMES[link]} | {d:g} | {label} | "
                    f"{count_true(r, 'arrived')}/{len(r)} | "
                    f"{fmt(col(done, 'time_s'), 1) if done else '-'} | "
                    f"{fmt(col(done, 'err_mean_cm')) if done else '-'} | "
                    f"{fmt(col(done, 'err_max_cm')) if done else '-'} | "
                    f"{count_true(r, 'collided')} | {fmt(col(r, 'mean_gain'))} |"
                )
    notes = [
        "- Paper: delays of 0.1-1.2 s (III.B), max error 20 cm at 1.2 s; no curve beyond.",
        f"- Ours: {len(rows)} runs; scenes: "
        + ", ".join(sorted({str(r["scene"]) for r in rows}))
        + f"; jitter {100 * JITTER_FRACTION:g} % of the delay, normal. Time and errors "
        "are over the runs that arrived.",
        f"- Collisions over all runs: {count_true(rows, 'collided')}.",
        f"- Command link only: the UGV judges a command's age by the link's round trip, "
        f"twice its one-way delay, and refuses any that may be older than "
        f"{MAX_COMMAND_AGE_S:g} s (ugv_client.intake.MAX_COMMAND_AGE_S), which admits "
        f"up to {(MAX_COMMAND_AGE_S - 1.5) / 2:g} s of round trip with its jitter; "
        "beyond, the UGV stands, by design.",
    ]
    default = [r for r in rows if r["gsm"] == "gsm+predict" and float(r["delay_s"]) <= 2.0]
    if default:
        notes.append(
            f"- GSM + prediction (the server's default) up to 2.0 s, every link case: "
            f"{count_true(default, 'arrived')}/{len(default)} arrived, "
            f"{count_true(default, 'collided')} collisions."
        )
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![curve](delay_curve.png)\n"


EXPERIMENT = Experiment(
    "delay-curve", "III.B, swept past its 1.2 s", "where each arm collapses with delay",
    curve_specs,
    curve_report,
)  # fmt: skip
