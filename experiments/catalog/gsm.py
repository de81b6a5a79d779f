"""``gsm`` (ref. 11): the Gain Scheduler Middleware, with and without prediction,
against delay (jitter 10 % of the delay); then, at 1.2 s, UGVs that drive unlike the
model the predictor assumes, under the shipped schedule and at the full gain with the
trust in the prediction ignored."""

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


# How the UGV differs from the predictor's model (RunSpec fields), at MISMATCH_DELAY.
MISMATCHES: dict[str, dict[str, float]] = {
    "motor lag 0.7x": {"lag_scale": 0.7},
    "motor lag 1.3x": {"lag_scale": 1.3},
    "speed 0.9x": {"speed_scale": 0.9},
    "speed 1.1x": {"speed_scale": 1.1},
    "slip noise 0.05": {"slip_noise": 0.05},
    "lag 1.3x, speed 0.9x, slip 0.05": {"lag_scale": 1.3, "speed_scale": 0.9, "slip_noise": 0.05},
}
MISMATCH_DELAY = 1.2
# The predicted loop as scheduled, and at the table's top gain whatever the trust.
MISMATCH_ARMS = {"gsm+predict": "schedule by delay and trust", "fixed+predict": "gain 3 always"}


def gsm_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    delays = (0.3, 1.2) if reduced else GSM_DELAYS
    drives = dict(list(MISMATCHES.items())[1:2]) if reduced else MISMATCHES
    return [
        RunSpec("gsm", MAIN_SCENE, delay_s=d, jitter_s=0.1 * d, gsm=v, seed=s)
        for v in GSM_NAMES for d in delays for s in seeds_of(seeds)
    ] + [
        RunSpec("gsm", MAIN_SCENE, delay_s=MISMATCH_DELAY, jitter_s=0.1 * MISMATCH_DELAY,
                gsm=arm, fixed_gain=3.0 if arm == "fixed+predict" else None, seed=s,
                extra={"drive": name}, **fields)  # type: ignore[arg-type]
        for name, fields in drives.items() for arm in MISMATCH_ARMS for s in seeds_of(seeds)
    ]  # fmt: skip


def gsm_report(rows: list[Row], out: Path) -> str:
    drifting = [r for r in rows if r.get("drive")]
    rows = [r for r in rows if not r.get("drive")]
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
        notes.append(
            f"- Ours at 1.2 s, max error: no GSM {m12['off']:.2f} cm, GSM {m12['gsm']:.2f} cm, "
            f"GSM + prediction {m12['gsm+predict']:.2f} cm, prediction alone "
            f"{m12['predict']:.2f} cm (target 5 cm for GSM + prediction)."
        )
        low = min(delays)
        t_low = mean_sd(col(by.get(("gsm+predict", low), []), "time_s"))[0]
        t_12 = mean_sd(col(by.get(("gsm+predict", 1.2), []), "time_s"))[0]
        notes.append(
            f"- Delay-invariance, GSM + prediction (the server's default): {t_low:.1f} s at "
            f"{low} s, {t_12:.1f} s at 1.2 s, {t_12 / t_low:.2f}x (target <= 1.15x, and "
            "<= 14.9 s at 0.1 s)."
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
    text = "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n" + images + "\n"
    if drifting:
        text += "\n" + mismatch_report(drifting)
    return text


def mismatch_report(rows: list[Row]) -> str:
    """The predicted loop with UGVs unlike its model: how it degrades, and whether the
    schedule keeps it safe where the full gain does not."""
    by = group(rows, "drive", "gsm")
    lines = [
        f"UGVs unlike the predictor's model, at {MISMATCH_DELAY} s:",
        "",
        "| UGV | gain | prediction error (cm) | mean error (cm) | max error (cm) | "
        "time (s) | mean gain | collisions | arrived |",
        "|---|---|---:|---:|---:|---:|---:|---:|---:|",
    ]
    for name in MISMATCHES:
        for arm, label in MISMATCH_ARMS.items():
            r = by.get((name, arm), [])
            if not r:
                continue
            lines.append(
                f"| {name} | {label} | {fmt(col(r, 'pred_err_mean_cm'))} | "
                f"{fmt(col(r, 'err_mean_cm'))} | {fmt(col(r, 'err_max_cm'))} | "
                f"{fmt(col(r, 'time_s'), 1)} | {fmt(col(r, 'mean_gain'))} | "
                f"{count_true(r, 'collided')} | {count_true(r, 'arrived')}/{len(r)} |"
            )
    lag = [r for r in rows if r["gsm"] == "gsm+predict" and "lag" in str(r["drive"])
           and "speed" not in str(r["drive"])]  # fmt: skip
    if lag:
        worst = max(col(lag, "err_max_cm"))
        lines += [
            "",
            f"- Motor lag +-30 % at {MISMATCH_DELAY} s, as scheduled: worst max error "
            f"{worst:.2f} cm, {count_true(lag, 'collided')} collisions (target 8 cm, 0).",
        ]
    return "\n".join(lines) + "\n"


EXPERIMENT = Experiment("gsm", "ref. 11", "GSM and prediction against delay", gsm_specs, gsm_report)
