"""``ispace experiment NAME|all [--out DIR] [--seeds K] [--workers W] [--reduced]
[--max-time S] [--executor process|serial|dask] [--scheduler tcp://HOST:PORT]``.

Runs the paper's experiments in the virtual-time harness and writes, per experiment,
``DIR/NAME/runs.csv``, PNG plots and ``summary.md``; ``all`` also writes
``DIR/summary.md`` with every summary. The runs execute where ``--executor`` says
(:mod:`experiments.executors`); the rows do not depend on it.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from dataclasses import replace
from pathlib import Path
from typing import TYPE_CHECKING, Any

from experiments.arguments import number
from experiments.choices import EXPERIMENT_NAMES
from experiments.executors import DEFAULT_EXECUTOR, add_executor_arguments, open_executor
from shared.errors import InvalidParameter, UnreadableInput

# The catalog and the runs (the simulation, numba, OpenCV, matplotlib) are imported
# where they are used: ``ispace experiment --help`` loads none of them.
if TYPE_CHECKING:
    from experiments.catalog import Experiment
    from experiments.runner import RunSpec


def register(sub: Any) -> None:
    p = sub.add_parser(
        "experiment",
        help="reproduce the paper's experiments (tables, CSV, plots)",
        description="Experiments: " + ", ".join(EXPERIMENT_NAMES) + ", or all.",
    )
    p.add_argument("name", help="an experiment name, or 'all'")
    p.add_argument("--out", type=Path, default=Path("results"), help="output folder")
    p.add_argument("--seeds", type=int, default=5, help="seeds per point (default 5)")
    p.add_argument("--workers", type=int, default=2, help="worker processes (default 2)")
    p.add_argument("--reduced", action="store_true", help="a 2-point grid, for quick checks")
    p.add_argument(
        "--max-time",
        type=number(0.0, 86_400.0, open_low=True),
        default=None,
        metavar="S",
        help="end every run after at most S simulated seconds (a smoke run of the "
        "outputs; the figures of runs cut short are not the experiment's)",
    )
    add_executor_arguments(p)
    p.add_argument(
        "--networked",
        action="store_true",
        help="with 'delay': rerun 0.1, 0.6 and 1.2 s over real processes and proxies",
    )
    p.set_defaults(run=run_command)


def run_command(args: argparse.Namespace) -> int:
    from experiments.catalog import EXPERIMENTS

    if args.name != "all" and args.name not in EXPERIMENTS:
        raise InvalidParameter(
            f"unknown experiment {args.name!r}; choose one of {', '.join(EXPERIMENTS)} or all"
        )
    if args.seeds < 1 or args.workers < 1:
        raise InvalidParameter("--seeds and --workers must be at least 1")
    if args.networked:
        if args.executor != DEFAULT_EXECUTOR or args.scheduler is not None:
            raise InvalidParameter("--networked runs real processes: it takes no --executor")
        if args.name != "delay":
            raise InvalidParameter("--networked goes with the 'delay' experiment")
        from experiments.networked import run_networked

        run_networked(args.out)
        print(f"wrote {args.out / 'delay-networked' / 'summary.md'}")
        return 0
    chosen = list(EXPERIMENTS.values()) if args.name == "all" else [EXPERIMENTS[args.name]]
    summaries = run_experiments(
        chosen,
        args.out,
        args.seeds,
        args.workers,
        args.reduced,
        executor=args.executor,
        scheduler=args.scheduler,
        max_time_s=args.max_time,
    )
    if args.name == "all":
        index = args.out / "summary.md"
        index.write_text("\n\n".join(summaries) + "\n")
        print(f"wrote {index}")
    return 0


def run_experiments(
    chosen: list[Experiment],
    out: Path,
    seeds: int,
    workers: int,
    reduced: bool,
    executor: str = DEFAULT_EXECUTOR,
    scheduler: str | None = None,
    max_time_s: float | None = None,
) -> list[str]:
    """Run every spec of the chosen experiments in one sweep (on the ``executor`` of
    :func:`~experiments.executors.open_executor`), then write their reports. With
    ``max_time_s`` every run ends by then (a smoke run: its figures are not the
    experiment's, and its summaries say so)."""
    from tqdm import tqdm

    from experiments.runner import run_specs, write_csv

    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as exc:
        raise UnreadableInput(f"{out}: cannot create the output folder ({exc.strerror})") from exc
    if not os.access(out, os.W_OK | os.X_OK):  # found now, not after the runs
        raise UnreadableInput(f"{out}: the output folder cannot be written (permission denied)")
    specs: list[RunSpec] = [s for e in chosen for s in e.specs(seeds, reduced)]
    if max_time_s is not None:
        specs = [replace(s, max_time_s=min(s.max_time_s, max_time_s)) for s in specs]
    t0 = time.perf_counter()
    with open_executor(executor, workers, scheduler) as pool:  # the bar starts once it is up
        bar = tqdm(total=len(specs), desc="runs", unit="run", file=sys.stderr)

        def progress(done: int, total: int) -> None:
            bar.update(1)

        try:
            rows = run_specs(specs, executor=pool, progress=progress)
        finally:
            bar.close()
    summaries = []
    for experiment in chosen:
        folder = out / experiment.name
        folder.mkdir(exist_ok=True)
        mine = [r for r in rows if r["experiment"] == experiment.name]
        write_csv(folder / "runs.csv", mine)
        body = experiment.report(mine, folder)
        command = f"ispace experiment {experiment.name} --seeds {seeds}" + (
            " --reduced" if reduced else ""
        )
        cut = ""
        if max_time_s is not None:
            command += f" --max-time {max_time_s:g}"
            cut = (
                f" **A smoke run: every run ended by {max_time_s:g} simulated s, so these "
                "are not the experiment's figures.**"
            )
        text = (
            f"## {experiment.name}: {experiment.shows} (paper {experiment.paper})\n\n"
            f"Made by `{command}`: {len(mine)} runs, mean ± standard deviation over "
            f"{seeds} seed(s).{cut}\n\n{body}"
        )
        (folder / "summary.md").write_text(text)
        summaries.append(text.replace("](", f"]({experiment.name}/"))
        print(f"wrote {folder}/summary.md")
    print(f"{len(specs)} runs in {time.perf_counter() - t0:.0f} s")
    return summaries
