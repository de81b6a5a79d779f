"""``gsm`` (ref. 11): the Gain Scheduler Middleware, with and without prediction,
against delay (jitter 10 % of the delay)."""

from __future__ import annotations

import math
from pathlib import Path

from experiments.catalog.common import (
    MAIN_SCENE,
    Experiment,
    Row,
    col,
    count_true,
    delay_metric_series,
    fmt,
    group,
    mean_sd,
    seeds_of,
)
from experiments.plots import delay_metric_plots
from experiments.runner import RunSpec

GSM_DELAYS = (0.1, 0.3, 0.6, 0.9, 1.2, 1.5)
GSM_NAMES = {
    "off": "no GSM",
    "gsm": "GSM",
    "gsm+predict": "GSM + prediction",
    "predict": "prediction alone",
}


def gsm_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    delays = (0.3, 1.2) if reduced else GSM_DELAYS
    return [
        RunSpec("gsm", MAIN_SCENE, delay_s=d, jitter_s=0.1 * d, gsm=v, seed=s)
        for v in GSM_NAMES for d in delays for s in seeds_of(seeds)
    ]  # fmt: skip


def gsm_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "gsm", "delay_s")
    delays = sorted({float(r["delay_s"]) for r in rows})
    metrics = delay_metric_series(by, delays, GSM_NAMES)
    delay_metric_plots(out, delays, metrics, "Gain Scheduler Middleware")
    lines = [
        "| delay (s) | variant | mean error (cm) | max error (cm) | time (s) | mean gain | "
        "collisions | arrived |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for d in delays:
        for variant, label in GSM_NAMES.items():
            r = by.get((variant, d), [])
            if not r:
                continue
            lines.append(
                f"| {d} | {label} | {fmt(col(r, 'err_mean_cm'))} | {fmt(col(r, 'err_max_cm'))} | "
                f"{fmt(col(r, 'time_s'), 1)} | {fmt(col(r, 'mean_gain'))} | "
                f"{count_true(r, 'collided')} | {count_true(r, 'arrived')}/{len(r)} |"
            )
    notes = [
        "- Paper: the GSM (ref. 11) scales the controller's output with the measured "
        "network delay; prediction across the delay goes beyond the paper."
    ]
    at = max(delays)
    worst = {v: max(col(by.get((v, at), []), "err_max_cm") or [math.nan]) for v in GSM_NAMES}
    if 1.2 in delays:
        m12 = {v: mean_sd(col(by.get((v, 1.2), []), "err_max_cm"))[0] for v in GSM_NAMES}
        ratio = m12["off"] / m12["gsm+predict"] if m12["gsm+predict"] else math.nan
        notes.append(
            f"- Ours at 1.2 s, max error: no GSM {m12['off']:.2f} cm, GSM {m12['gsm']:.2f} cm, "
            f"GSM + prediction {m12['gsm+predict']:.2f} cm, prediction alone "
            f"{m12['predict']:.2f} cm (no GSM / GSM + prediction = {ratio:.2f}x; "
            "target 10 cm, and 2x better with prediction)."
        )
    collisions = count_true(rows, "collided")
    notes.append(
        f"- Collisions over all {len(rows)} runs: {collisions}. Worst max error at "
        f"{at} s: " + ", ".join(f"{GSM_NAMES[v]} {w:.2f} cm" for v, w in worst.items()) + "."
    )
    notes.append(
        "- The table beta(tau) comes from `ispace calibrate-gsm` (package data "
        "`server/control/gsm_table.json`); jitter is 10 % of the delay, normal."
    )
    images = "![max](max_error.png) ![mean](mean_error.png) ![time](total_time.png)"
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n" + images + "\n"


EXPERIMENT = Experiment("gsm", "ref. 11", "GSM and prediction against delay", gsm_specs, gsm_report)
