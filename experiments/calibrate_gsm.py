"""``ispace calibrate-gsm``: compute the Gain Scheduler Middleware's table offline.

A virtual-time sweep over loop delay x gain: for each delay, every candidate gain beta
scales the controller's output (no prediction) on the calibration scenes; the gain with
the lowest cost wins. The cost, per run, averaged over scenes and seeds:

    cost = mean_error_cm + 0.25 * max_error_cm + 0.05 * time_s + 100 * (collided or not arrived)

so a collision or a failure outweighs any accuracy or speed. The table is written, with
the command that made it, to ``./gsm_table.json`` unless ``--out`` says otherwise: the
table the server loads is package data (``server/control/gsm_table.json``), replaced only
when that path is given explicitly.
"""

from __future__ import annotations

import argparse
import statistics
import sys
from pathlib import Path
from typing import Any

from tqdm import tqdm

import server.control
from experiments.catalog import is_true
from experiments.runner import RunSpec, run_specs
from server.control.gsm import GainSchedule
from shared.errors import InvalidParameter, UnreadableInput

DELAYS = (0.0, 0.3, 0.6, 0.9, 1.2, 1.5)
GAINS = (0.5, 0.75, 1.0, 1.5, 2.0, 3.0)
SCENES = ("several-boxes", "cluttered-room")
TABLE = Path(server.control.__file__).parent / "gsm_table.json"  # what the server loads
DEFAULT_OUT = Path("gsm_table.json")


def cost(row: dict[str, Any]) -> float:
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
            "Compute the Gain Scheduler Middleware's table offline: for each loop delay "
            f"({', '.join(f'{d:g}' for d in DELAYS)} s) run every gain "
            f"({', '.join(f'{g:g}' for g in GAINS)}) on the scenes {', '.join(SCENES)} in "
            "virtual time and keep the gain of lowest cost (mean error + 0.25 x max error "
            "+ 0.05 x time + 100 per failure). It writes a new table; the server keeps "
            f"loading its packaged one ({TABLE}) unless you pass that path to --out."
        ),
    )
    p.add_argument(
        "--out",
        type=Path,
        default=DEFAULT_OUT,
        metavar="PATH",
        help=f"where to write the table (default ./{DEFAULT_OUT}; give {TABLE} to replace "
        "the table the server loads)",
    )
    p.add_argument(
        "--seeds", type=int, default=1, help="seeds per delay, gain and scene (default 1)"
    )
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.set_defaults(run=run_command)


def run_command(args: argparse.Namespace) -> int:
    if args.seeds < 1 or args.workers < 1:
        raise InvalidParameter("--seeds and --workers must be at least 1")
    if not args.out.parent.is_dir():  # found now, not after the sweep
        raise UnreadableInput(f"--out: the folder {str(args.out.parent)!r} does not exist")
    specs = [
        RunSpec("calibrate-gsm", scene, delay_s=d, gsm="fixed", fixed_gain=g, seed=s,
                jitter_s=0.1 * d, max_time_s=240.0)
        for d in DELAYS for g in GAINS for scene in SCENES for s in range(args.seeds)
    ]  # fmt: skip
    bar = tqdm(total=len(specs), desc="calibration runs", unit="run", file=sys.stderr)
    try:
        rows = run_specs(specs, workers=args.workers, progress=lambda done, total: bar.update(1))
    finally:
        bar.close()
    best: list[float] = []
    costs: dict[str, dict[str, float]] = {}
    for d in DELAYS:
        by_gain = {
            g: statistics.fmean(cost(r) for r in rows if r["delay_s"] == d and r["fixed_gain"] == g)
            for g in GAINS
        }
        costs[str(d)] = {str(g): round(c, 3) for g, c in by_gain.items()}
        best.append(min(by_gain, key=lambda g: by_gain[g]))
    schedule = GainSchedule(
        DELAYS,
        tuple(best),
        {
            "command": f"ispace calibrate-gsm --seeds {args.seeds}",
            "cost": "mean_error_cm + 0.25 * max_error_cm + 0.05 * time_s + 100 * failed",
            "scenes": list(SCENES),
            "gains_tried": list(GAINS),
            "jitter": "10 % of the delay",
            "costs": costs,
        },
    )
    try:
        args.out.write_text(schedule.to_json() + "\n")
    except OSError as exc:
        raise UnreadableInput(f"{args.out}: cannot be written ({exc.strerror or exc})") from exc
    for d, g in zip(DELAYS, best, strict=True):
        print(f"delay {d:.1f} s -> gain {g}")
    print(f"wrote {args.out}")
    return 0
