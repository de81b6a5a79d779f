"""Runs per second of one sweep, serial, on the process pool and on Dask.

    python -m bench.sweep [--runs N] [--workers W] [--max-time S] [--cold-cache | --no-probe]
                          [--json]

The same N runs (several-boxes, seeds 0..N-1, delays 0.1 / 0.3 / 0.6 / 1.2 s in turn,
each to arrival or ``--max-time`` virtual seconds) go through
``experiments.runner.run_specs`` on each executor of ``experiments.executors``, as
``ispace experiment --executor ...`` runs them:

- ``serial`` (the baseline): this process, one run after the other, after a warm-up;
- ``process``: today's default, a ``ProcessPoolExecutor`` of W processes (no warm-up:
  each process imports and loads its kernels in its first run);
- ``dask``: a ``LocalCluster`` of W one-thread worker processes, each warmed up
  (``warm_up``) before the sweep.

Each line gives the time to open the executor (Dask: start the cluster and warm its
workers up), the sweep, and the total to its close; runs/s is N over the total (what
the user waits for) and over the sweep alone; and whether the rows equal the serial
ones, the wall-clock columns aside (they must).

Then, on Dask, what each worker's first run costs against its later ones, with the
warm-up and without, on one spec repeated (3 per worker): the numba kernels a call made
ready (compiled, or loaded from numba's cache) show that they are made once per worker
process, never per run. ``--cold-cache`` repeats it with an empty numba cache
(``NUMBA_CACHE_DIR`` in a scratch folder), so that the warm-up compiles every kernel;
``--no-probe`` leaves this part out.
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import tempfile
import time
from collections import defaultdict
from concurrent.futures import Executor
from dataclasses import dataclass
from typing import Any

from experiments.executors import (
    EXECUTORS,
    WALL_CLOCK_COLUMNS,
    WorkerRun,
    dask_client,
    execute_traced,
    open_executor,
    warm_up,
    warm_workers,
)
from experiments.runner import RunSpec, run_specs

DELAYS = (0.1, 0.3, 0.6, 1.2)
REPEATS_PER_WORKER = 3


@dataclass(frozen=True)
class Sweep:
    executor: str
    start_s: float
    sweep_s: float
    total_s: float
    runs: int
    rows_equal: bool | None  # to the serial rows; None for serial itself

    @property
    def runs_per_s(self) -> float:
        return self.runs / self.total_s

    @property
    def sweep_runs_per_s(self) -> float:
        return self.runs / self.sweep_s


def specs_of(runs: int, max_time_s: float) -> list[RunSpec]:
    return [
        RunSpec("sweep", "several-boxes", delay_s=DELAYS[i % len(DELAYS)], seed=i,
                max_time_s=max_time_s)
        for i in range(runs)
    ]  # fmt: skip


def comparable(rows: list[dict[str, Any]]) -> list[dict[str, Any]]:
    return [{k: v for k, v in r.items() if k not in WALL_CLOCK_COLUMNS} for r in rows]


def time_sweep(kind: str, specs: list[RunSpec], workers: int) -> tuple[Sweep, list[dict[str, Any]]]:
    t0 = time.perf_counter()
    with open_executor(kind, workers) as pool:
        if kind == "serial":
            warm_up()  # as Dask's workers are; the process pool's are not
        t1 = time.perf_counter()
        rows = run_specs(specs, executor=pool)
        t2 = time.perf_counter()
    t3 = time.perf_counter()
    return Sweep(kind, t1 - t0, t2 - t1, t3 - t0, len(specs), None), rows


def first_and_later(
    workers: int, spec: RunSpec, warm: bool
) -> tuple[list[WorkerRun], dict[int, list[WorkerRun]]]:
    """The warm-up of every worker (if ``warm``), and per worker its runs in order."""
    with dask_client(workers) as client:
        warmed = warm_workers(client) if warm else []
        executor: Executor = client.get_executor(pure=False)
        futures = [
            executor.submit(execute_traced, spec) for _ in range(REPEATS_PER_WORKER * workers)
        ]
        calls = [f.result() for f in futures]
        executor.shutdown()
    by_worker: dict[int, list[WorkerRun]] = defaultdict(list)
    for call in sorted(calls, key=lambda c: (c.pid, c.started)):
        by_worker[call.pid].append(call)
    return warmed, dict(by_worker)


def worker_table(
    label: str, warmed: list[WorkerRun], by_worker: dict[int, list[WorkerRun]]
) -> list[dict[str, Any]]:
    lines = []
    warm_of = {w.pid: w for w in warmed}
    for n, (pid, calls) in enumerate(sorted(by_worker.items()), start=1):
        first, later = calls[0], calls[1:]
        w = warm_of.get(pid)
        lines.append({
            "case": label,
            "worker": n,
            "warm_up_s": None if w is None else round(w.seconds, 2),
            "warm_up_kernels": None if w is None else (w.new_kernels, w.compiled),
            "first_s": round(first.seconds, 2),
            "first_kernels": (first.new_kernels, first.compiled),
            "later_median_s": (
                round(statistics.median(c.seconds for c in later), 2) if later else None
            ),
            "later_kernels": (sum(c.new_kernels for c in later), sum(c.compiled for c in later)),
            "later_runs": len(later),
        })  # fmt: skip
    return lines


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--runs", type=int, default=8, help="runs in the sweep (default 8)")
    p.add_argument("--workers", type=int, default=2, help="processes / Dask workers (default 2)")
    p.add_argument("--max-time", type=float, default=240.0, help="virtual seconds a run may last")
    p.add_argument(
        "--cold-cache", action="store_true", help="also time workers with an empty numba cache"
    )
    p.add_argument(
        "--no-probe", action="store_true", help="leave out each worker's first run against later"
    )
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args()

    specs = specs_of(args.runs, args.max_time)
    sweeps: list[Sweep] = []
    baseline: list[dict[str, Any]] = []
    for kind in ("serial", *[k for k in EXECUTORS if k != "serial"]):
        sweep, rows = time_sweep(kind, specs, args.workers)
        if kind == "serial":
            baseline = comparable(rows)
        else:
            sweep = Sweep(sweep.executor, sweep.start_s, sweep.sweep_s, sweep.total_s,
                          sweep.runs, comparable(rows) == baseline)  # fmt: skip
        sweeps.append(sweep)

    # One spec, repeated: each worker's first run against its later ones.
    probe = RunSpec("sweep", "several-boxes", delay_s=0.3, max_time_s=min(args.max_time, 10.0))
    workers_lines: list[dict[str, Any]] = []
    if not args.no_probe:
        workers_lines += worker_table(
            "no warm-up", *first_and_later(args.workers, probe, warm=False)
        )
        workers_lines += worker_table("warm-up", *first_and_later(args.workers, probe, warm=True))
    if args.cold_cache and not args.no_probe:
        with tempfile.TemporaryDirectory(prefix="numba-cache-") as cache:
            os.environ["NUMBA_CACHE_DIR"] = cache  # the workers spawned now inherit it
            try:
                workers_lines += worker_table(
                    "warm-up, empty cache", *first_and_later(args.workers, probe, warm=True)
                )
            finally:
                del os.environ["NUMBA_CACHE_DIR"]

    if args.json:
        print(json.dumps({
            "runs": args.runs, "workers": args.workers, "max_time_s": args.max_time,
            "sweeps": [
                {"executor": s.executor, "start_s": round(s.start_s, 2),
                 "sweep_s": round(s.sweep_s, 2), "total_s": round(s.total_s, 2),
                 "runs_per_s": round(s.runs_per_s, 3),
                 "sweep_runs_per_s": round(s.sweep_runs_per_s, 3), "rows_equal": s.rows_equal}
                for s in sweeps
            ],
            "workers_first_vs_later": workers_lines,
        }, indent=2))  # fmt: skip
        return

    serial = sweeps[0]
    print(
        f"{args.runs} runs (several-boxes, seeds 0-{args.runs - 1}, delays "
        f"{' / '.join(f'{d:g}' for d in DELAYS)} s, up to {args.max_time:g} s virtual), "
        f"{args.workers} workers, {os.cpu_count()} cores"
    )
    print(
        "| executor | start s | sweep s | total s | runs/s | runs/s, sweep only | vs serial "
        "| rows = serial's |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---|")
    names = {
        "serial": "serial (baseline)",
        "process": f"process pool, {args.workers} processes",
        "dask": f"Dask LocalCluster, {args.workers} workers",
    }
    for s in sweeps:
        equal = "-" if s.rows_equal is None else ("yes" if s.rows_equal else "**NO**")
        print(
            f"| {names[s.executor]} | {s.start_s:.1f} | {s.sweep_s:.1f} | {s.total_s:.1f} | "
            f"{s.runs_per_s:.3f} | {s.sweep_runs_per_s:.3f} | "
            f"{s.runs_per_s / serial.runs_per_s:.2f}x | {equal} |"
        )
    if not workers_lines:
        return
    print(
        f"\nOn Dask, one spec ({probe.scene}, delay {probe.delay_s:g} s, {probe.max_time_s:g} s "
        f"virtual) {REPEATS_PER_WORKER} times per worker; kernels = numba kernels made ready "
        "during the call (of which compiled, not loaded from the cache):"
    )
    print(
        "| case | worker | warm-up s | warm-up kernels | first run s | first run kernels "
        "| later runs s (median) | later runs kernels |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")

    def kernels(pair: tuple[int, int] | None) -> str:
        return "-" if pair is None else f"{pair[0]} ({pair[1]} compiled)"

    for line in workers_lines:
        warm = "-" if line["warm_up_s"] is None else f"{line['warm_up_s']:.2f}"
        later = "-" if line["later_median_s"] is None else f"{line['later_median_s']:.2f}"
        print(
            f"| {line['case']} | {line['worker']} | {warm} | {kernels(line['warm_up_kernels'])} | "
            f"{line['first_s']:.2f} | {kernels(line['first_kernels'])} | {later} | "
            f"{kernels(line['later_kernels'])} |"
        )


if __name__ == "__main__":
    main()
