"""``ispace calibrate-gsm``: compute the Gain Scheduler Middleware's tables offline.

One table per variant, each from a virtual-time sweep in which a fixed gain beta scales
the controller's output on the calibration scenes; per cell the gain of lowest cost
wins. The cost, per run, averaged over scenes and seeds:

    cost = mean_error_cm + 0.25 * max_error_cm + 0.05 * time_s + 100 * (collided or not arrived)

so a collision or a failure outweighs any accuracy or speed.

* ``gsm`` (GSM alone, Tipsuwan and Chow's): delay x gain, the nominal UGV. The gain is
  indexed by the loop delay.
* ``gsm+predict`` (GSM with the pose prediction): delay x gain x drive, where the drives
  are the nominal UGV and UGVs unlike the predictor's model (motor lag 0.7x and 1.3x, and
  a slipping UGV 10 % slow). Each run also measures how far the prediction was from the
  poses later seen (``server.control.gsm.PredictionCheck``). The gain is indexed by the
  delay and by that error. The cost above would trade accuracy for time at rates set
  for the unpredicted loop, so this table is chosen by the predicted loop's own goal, a
  slow link that costs neither time nor accuracy: at each delay, the cell of error ``e``
  pools the drives whose prediction erred by at most ``e`` (and those the error cannot
  tell from the best-predicted one, within ``TIE``) and takes the highest gain at which
  every pooled run arrived, without a collision, within ``ACCURATE_CM`` of the ideal
  path; if none did, the gain whose worst pooled run strayed least. A worse prediction
  pools more drives, and no gain may rise with the error nor with the delay.

The tables are written, with the command that made them, to ``./gsm_table.json`` unless
``--out`` says otherwise (a variant not recalibrated keeps the table the file had): the
tables the server loads are package data (``server/control/gsm_table.json``), replaced
only when that path is given explicitly.
"""

from __future__ import annotations

import argparse
import csv
import json
import math
import statistics
import sys
from collections.abc import Iterable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import server.control
from experiments.arguments import unwritable, writable_path
from experiments.executors import add_executor_arguments, open_executor
from shared.errors import InvalidParameter, UnreadableInput

# The runs (the simulation, numba, OpenCV) and the server's schedules are imported where
# they are used: ``ispace calibrate-gsm --help`` loads none of them.
if TYPE_CHECKING:
    from experiments.runner import RunSpec
    from server.control.gsm import GainSchedule, TrustSchedule

DELAYS = (0.0, 0.3, 0.6, 0.9, 1.2, 1.5)
GAINS = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
SCENES = ("several-boxes", "cluttered-room")
# The predicted loop: the delay-curve experiment's range, and gains from GSM's lowest
# useful one up; the drives it is calibrated on (name -> RunSpec fields).
PREDICT_DELAYS = (0.0, 0.6, 1.2, 1.5, 2.0, 2.5)
PREDICT_GAINS = (1.0, 1.5, 2.0, 3.0)
NOMINAL = "nominal"
DRIVES: dict[str, dict[str, float]] = {
    NOMINAL: {},
    "lag 0.7x": {"lag_scale": 0.7},
    "lag 1.3x": {"lag_scale": 1.3},
    "slipping, 10 % slow": {"speed_scale": 0.9, "slip_noise": 0.05},
}
ERRORS_CM = (0.5, 1.0, 1.5, 2.0, 3.0, 5.0, 8.0)  # the predicted loop's trust axis
# Drives whose prediction errors lie within this factor of the best-predicted one's are
# ones the trust measure cannot tell apart: they share its cells.
TIE = 1.25
# How far from the ideal path a predicted run may stray at the gain it is given: the
# delay-free loop's own worst (~4.6 cm at the start, where the look-ahead cuts a dip)
# with a centimetre and a half of room.
ACCURATE_CM = 6.0
VARIANTS = ("gsm", "gsm+predict")
COST = "mean_error_cm + 0.25 * max_error_cm + 0.05 * time_s + 100 * failed"
TABLE = Path(server.control.__file__).parent / "gsm_table.json"  # what the server loads
DEFAULT_OUT = Path("gsm_table.json")


def cost(row: dict[str, Any]) -> float:
    from experiments.catalog import is_true

    failed = is_true(row["collided"]) or not is_true(row["arrived"])
    return (
        float(row["err_mean_cm"])
        + 0.25 * float(row["err_max_cm"])
        + 0.05 * float(row["time_s"])
        + 100.0 * failed
    )


def register(sub: Any) -> None:
    p = sub.add_parser(
        "calibrate-gsm",
        help="compute the GSM gain table (virtual-time sweep)",
        description=(
            "Compute the Gain Scheduler Middleware's tables offline, one per variant. "
            f"GSM alone: for each loop delay ({', '.join(f'{d:g}' for d in DELAYS)} s) run "
            f"every gain ({', '.join(f'{g:g}' for g in GAINS)}) on {', '.join(SCENES)}. "
            "GSM with prediction: delays "
            f"{', '.join(f'{d:g}' for d in PREDICT_DELAYS)} s, gains "
            f"{', '.join(f'{g:g}' for g in PREDICT_GAINS)}, on UGVs that drive as the "
            f"model says and unlike it ({'; '.join(DRIVES)}), indexed by the delay and "
            "the prediction's measured error. Each cell keeps the gain of lowest cost "
            "(mean error + 0.25 x max error + 0.05 x time + 100 per failure). It writes "
            f"new tables; the server keeps loading its packaged ones ({TABLE}) unless you "
            "pass that path to --out."
        ),
    )
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        metavar="PATH",
        help=f"where to write the tables (default ./{DEFAULT_OUT}; give {TABLE} to replace "
        "the tables the server loads)",
    )
    p.add_argument(
        "--variant",
        choices=(*VARIANTS, "both"),
        default="both",
        help="which variant's table to calibrate (default both); the other keeps the "
        "table --out (or else the packaged file) has",
    )
    p.add_argument(
        "--seeds", type=int, default=1, help="seeds per delay, gain and scene (default 1)"
    )
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    add_executor_arguments(p)
    p.add_argument(
        "--runs",
        type=writable_path,
        default=None,
        metavar="CSV",
        help="also keep every calibration run's row in this CSV",
    )
    p.add_argument(
        "--from-runs",
        type=Path,
        default=None,
        metavar="CSV",
        help="make the tables from the rows a --runs CSV kept, without running again",
    )
    p.set_defaults(run=run_command)


def gsm_specs(seeds: int) -> list[RunSpec]:
    from experiments.runner import RunSpec

    return [
        RunSpec("calibrate-gsm", scene, delay_s=d, gsm="fixed", fixed_gain=g, seed=s,
                jitter_s=0.1 * d, max_time_s=240.0)
        for d in DELAYS for g in GAINS for scene in SCENES for s in range(seeds)
    ]  # fmt: skip


def predict_specs(seeds: int) -> list[RunSpec]:
    from experiments.runner import RunSpec

    return [
        RunSpec("calibrate-gsm", scene, delay_s=d, gsm="fixed+predict", fixed_gain=g, seed=s,
                jitter_s=0.1 * d, max_time_s=240.0, extra={"drive": name}, **fields)  # type: ignore[arg-type]
        for d in PREDICT_DELAYS for g in PREDICT_GAINS for name, fields in DRIVES.items()
        for scene in SCENES for s in range(seeds)
    ]  # fmt: skip


def mean_cost(rows: Iterable[dict[str, Any]]) -> float:
    return statistics.fmean(cost(r) for r in rows)


def gsm_table(rows: list[dict[str, Any]], seeds: int) -> GainSchedule:
    from server.control.gsm import GainSchedule

    best: list[float] = []
    costs: dict[str, dict[str, float]] = {}
    for d in DELAYS:
        by_gain = {
            g: mean_cost(r for r in rows if r["delay_s"] == d and r["fixed_gain"] == g)
            for g in GAINS
        }
        costs[str(d)] = {str(g): round(c, 3) for g, c in by_gain.items()}
        best.append(min(by_gain, key=lambda g: by_gain[g]))
    return GainSchedule(
        DELAYS,
        tuple(best),
        {
            "command": f"ispace calibrate-gsm --variant gsm --seeds {seeds}",
            "cost": COST,
            "scenes": list(SCENES),
            "gains_tried": list(GAINS),
            "jitter": "10 % of the delay",
            "costs": costs,
        },
    )


def good(row: dict[str, Any]) -> bool:
    """Arrived, without a collision, within ``ACCURATE_CM`` of the ideal path."""
    from experiments.catalog import is_true

    return (
        is_true(row["arrived"])
        and not is_true(row["collided"])
        and float(row["err_max_cm"]) <= ACCURATE_CM
    )


def pooled_gain(runs: list[dict[str, Any]]) -> float:
    """The highest gain at which every run of the pool was good; else (already outside
    the accuracy bound) the gain whose worst run strayed least, then the lower cost."""
    from experiments.catalog import is_true

    by_gain = {g: [r for r in runs if r["fixed_gain"] == g] for g in PREDICT_GAINS}
    fine = [g for g, mine in by_gain.items() if mine and all(good(r) for r in mine)]
    if fine:
        return max(fine)

    def worst(g: float) -> tuple[float, float]:
        mine = by_gain[g]
        failed = any(not is_true(r["arrived"]) or is_true(r["collided"]) for r in mine)
        stray = max(float(r["err_max_cm"]) for r in mine)
        return (math.inf if failed else stray, mean_cost(mine))

    return min((g for g in PREDICT_GAINS if by_gain[g]), key=worst)


def trust_row(runs: dict[str, list[dict[str, Any]]], error: dict[str, float]) -> list[float]:
    """One delay's gains along ``ERRORS_CM``, from each drive's runs and its mean
    prediction error: at error ``e`` the pool is the drives that erred by at most ``e``
    or are tied with the best-predicted one; no gain rises with the error."""
    by_error = sorted(runs, key=lambda name: error[name])
    tied = TIE * error[by_error[0]]
    out: list[float] = []
    for e in ERRORS_CM:
        pool = [name for name in by_error if error[name] <= max(e, tied)]
        gain = pooled_gain([r for name in pool for r in runs[name]])
        out.append(min(gain, out[-1]) if out else gain)
    return out


def predict_table(rows: list[dict[str, Any]], seeds: int) -> TrustSchedule:
    from server.control.gsm import TrustSchedule

    gains: list[list[float]] = []
    priors: list[float] = []
    detail: dict[str, dict[str, Any]] = {}
    for d in PREDICT_DELAYS:
        runs: dict[str, list[dict[str, Any]]] = {}
        error: dict[str, float] = {}
        cells: dict[str, Any] = {}
        for name in DRIVES:
            mine = [r for r in rows if r["delay_s"] == d and r["drive"] == name]
            runs[name] = mine
            error[name] = statistics.fmean(float(r["pred_err_mean_cm"]) for r in mine)
            cells[name] = {
                "prediction_error_cm": round(error[name], 3),
                "good_gains": [g for g in PREDICT_GAINS
                               if all(good(r) for r in mine if r["fixed_gain"] == g)],
                "max_error_cm": {
                    str(g): round(max(float(r["err_max_cm"]) for r in mine
                                      if r["fixed_gain"] == g), 2)
                    for g in PREDICT_GAINS
                },
            }  # fmt: skip
        detail[str(d)] = cells
        gains.append(trust_row(runs, error))
        priors.append(round(error[NOMINAL], 3))
    for i in range(1, len(gains)):  # nor may a gain rise with the delay
        gains[i] = [min(a, b) for a, b in zip(gains[i], gains[i - 1], strict=True)]
    return TrustSchedule(
        PREDICT_DELAYS,
        ERRORS_CM,
        tuple(tuple(row) for row in gains),
        prior_cm=tuple(priors),
        meta={
            "command": f"ispace calibrate-gsm --variant gsm+predict --seeds {seeds}",
            "cost": COST,
            "scenes": list(SCENES),
            "gains_tried": list(PREDICT_GAINS),
            "drives": {name: fields for name, fields in DRIVES.items()},
            "jitter": "10 % of the delay",
            "index": "loop delay bound (s) x smoothed prediction error (cm)",
            "prior": "before a check, the nominal UGV's prediction error at the delay",
            "rule": f"highest gain with every pooled run arrived, no collision, max error "
            f"<= {ACCURATE_CM:g} cm; else the lowest cost",
            "cells": detail,
        },
    )


def read_rows(path: Path) -> list[dict[str, Any]]:
    """The rows of a ``--runs`` CSV, with the numbers the tables are keyed by as floats."""
    try:
        with path.open(newline="") as fh:
            rows = list(csv.DictReader(fh))
    except OSError as exc:
        raise UnreadableInput(f"--from-runs: {path} cannot be read ({exc.strerror})") from exc
    if not rows or not {"delay_s", "fixed_gain", "gsm"} <= set(rows[0]):
        raise UnreadableInput(f"--from-runs: {path} holds no calibration runs")
    for r in rows:
        r["delay_s"] = float(r["delay_s"])
        r["fixed_gain"] = float(r["fixed_gain"])
    return rows


def existing_tables(out: Path) -> dict[str, Any]:
    """What ``out`` holds already (a variant not recalibrated keeps it), else the
    packaged tables."""
    for path in (out, TABLE):
        try:
            data: dict[str, Any] = json.loads(path.read_text())
        except (OSError, ValueError):
            continue
        return data if "gsm" in data else {"gsm": data}
    return {}


def run_command(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from experiments.runner import run_specs, write_csv

    if args.seeds < 1 or args.workers < 1:
        raise InvalidParameter("--seeds and --workers must be at least 1")
    problem = unwritable(args.out)  # found now, not after the sweep
    if problem is not None:
        raise UnreadableInput(f"--out: {problem}")
    chosen = VARIANTS if args.variant == "both" else (args.variant,)
    specs: list[RunSpec] = []
    if "gsm" in chosen:
        specs += gsm_specs(args.seeds)
    if "gsm+predict" in chosen:
        specs += predict_specs(args.seeds)
    if args.from_runs is not None:
        rows = read_rows(args.from_runs)
    else:
        bar = tqdm(total=len(specs), desc="calibration runs", unit="run", file=sys.stderr)
        try:
            with open_executor(args.executor, args.workers, args.scheduler) as pool:
                rows = run_specs(specs, executor=pool, progress=lambda done, total: bar.update(1))
        finally:
            bar.close()
    if args.runs is not None:
        write_csv(args.runs, rows)
    tables = existing_tables(args.out)
    if "gsm" in chosen:
        schedule = gsm_table([r for r in rows if r["gsm"] == "fixed"], args.seeds)
        tables["gsm"] = schedule.to_dict()
        for d, g in zip(schedule.delays_s, schedule.gains, strict=True):
            print(f"gsm          delay {d:.1f} s -> gain {g}")
    if "gsm+predict" in chosen:
        trust = predict_table([r for r in rows if r["gsm"] == "fixed+predict"], args.seeds)
        tables["gsm+predict"] = trust.to_dict()
        print("gsm+predict  gain by delay (rows) and prediction error (cm): "
              + " ".join(f"{e:g}" for e in trust.errors_cm))  # fmt: skip
        for d, row in zip(trust.delays_s, trust.gains, strict=True):
            print(f"             delay {d:.1f} s -> " + " ".join(f"{g:g}" for g in row))
    try:
        args.out.write_text(json.dumps(tables, indent=2) + "\n")
    except OSError as exc:
        raise UnreadableInput(f"{args.out}: cannot be written ({exc.strerror or exc})") from exc
    print(f"wrote {args.out}")
    return 0
