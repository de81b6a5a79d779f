"""Sweeps on Dask (experiments/executors.py): the rows are the process pool's, numba's
kernels are made ready once per worker, and nothing is left running afterwards.

Each test starts its own cluster on loopback (no dashboard, no fixed port) and checks
that the processes it started are gone at the end.
"""

from __future__ import annotations

import csv
import dataclasses
import os
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest
from distributed import Client, LocalCluster

import ispace_cli
from experiments.catalog import EXPERIMENTS
from experiments.executors import (
    WALL_CLOCK_COLUMNS,
    SerialExecutor,
    WorkerRun,
    execute_traced,
    open_executor,
)
from experiments.runner import RunSpec, run_specs


def is_resource_tracker(process: psutil.Process) -> bool:
    """multiprocessing's resource tracker: one per interpreter, started by its first
    spawned child (a Dask worker here) and ending with the interpreter, not a leak."""
    try:
        return "multiprocessing.resource_tracker" in " ".join(process.cmdline())
    except psutil.Error:
        return False


@pytest.fixture
def no_leaked_processes() -> Iterator[None]:
    """Every process started during the test has exited by its end."""
    me = psutil.Process()
    before = {p.pid for p in me.children(recursive=True)}
    yield
    new = [
        p for p in me.children(recursive=True) if p.pid not in before and not is_resource_tracker(p)
    ]
    _, alive = psutil.wait_procs(new, timeout=15)
    assert not alive, f"left running: {[(p.pid, p.cmdline()) for p in alive]}"


def read_rows(path: Path) -> list[dict[str, str]]:
    with path.open(newline="") as fh:
        return [
            {k: v for k, v in row.items() if k not in WALL_CLOCK_COLUMNS}
            for row in csv.DictReader(fh)
        ]


@pytest.mark.slow
def test_an_experiment_on_a_local_dask_cluster_writes_the_process_pools_csv(
    tmp_path: Path, no_leaked_processes: None
) -> None:
    csvs = {}
    for executor in ("process", "dask"):
        out = tmp_path / executor
        argv = ["experiment", "unreachable", "--reduced", "--seeds", "2", "--workers", "2"]
        assert ispace_cli.main([*argv, "--out", str(out), "--executor", executor]) == 0
        csvs[executor] = out / "unreachable" / "runs.csv"
    process, dask = (read_rows(csvs[k]) for k in ("process", "dask"))
    assert len(process) == 2
    assert [r["seed"] for r in process] == ["0", "1"]  # in the order of the specs
    assert dask == process
    # Only the wall-clock columns were left out: the header is the same too.
    assert csvs["dask"].read_text().splitlines()[0] == csvs["process"].read_text().splitlines()[0]


SPECS = [
    RunSpec("dask", "several-boxes", delay_s=0.6, jitter_s=0.1, gsm="gsm+predict", seed=2,
            max_time_s=3.0),
    RunSpec("dask", "mixed-shapes", planner="fm", seed=3, max_time_s=3.0),
    # Obstacles from every frame: the live re-solve's kernels, replans.
    dataclasses.replace(EXPERIMENTS["moving"].specs(1, True)[0], max_time_s=6.0),
]  # fmt: skip


@pytest.mark.slow
def test_a_cluster_given_by_its_scheduler_runs_warmed_up_workers_and_is_left_running(
    no_leaked_processes: None,
) -> None:
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address=None
    ) as cluster:
        with Client(cluster) as watcher:
            worker_pids = set(watcher.run(os.getpid).values())
        assert len(worker_pids) == 2 and os.getpid() not in worker_pids

        with open_executor("dask", scheduler=cluster.scheduler_address) as executor:
            runs: list[WorkerRun] = [
                f.result() for f in [executor.submit(execute_traced, s) for s in SPECS]
            ]
        # On the cluster's workers; the warm-up had made every kernel ready there, so
        # no run compiled or loaded one.
        assert {r.pid for r in runs} <= worker_pids
        assert [r.new_kernels for r in runs] == [0] * len(SPECS)
        assert any(int(r.row["replans"]) > 0 for r in runs)
        # Our client went away; the cluster and its workers did not.
        with Client(cluster) as watcher:
            assert set(watcher.run(os.getpid).values()) == worker_pids

    # The same rows as in this process, one run after the other.
    with open_executor("serial") as serial:
        here = run_specs(SPECS, executor=serial)
    drop = set(WALL_CLOCK_COLUMNS)
    assert [{k: v for k, v in r.row.items() if k not in drop} for r in runs] == [
        {k: v for k, v in r.items() if k not in drop} for r in here
    ]


def test_the_serial_executor_runs_in_this_process_and_reports_failures_by_the_future() -> None:
    with open_executor("serial") as executor:
        assert isinstance(executor, SerialExecutor)
        assert executor.submit(os.getpid).result() == os.getpid()
        failed = executor.submit(int, "not a number")
        with pytest.raises(ValueError):
            failed.result()


@pytest.mark.parametrize(
    ("flags", "message"),
    [
        (["--scheduler", "tcp://127.0.0.1:1"], "--scheduler goes with --executor dask"),
        (["--executor", "dask", "--scheduler", "tcp://127.0.0.1:1", "--networked"], "--networked"),
    ],
)
def test_executor_flags_that_do_not_go_together_are_refused(
    tmp_path: Path, capsys: pytest.CaptureFixture[str], flags: list[str], message: str
) -> None:
    argv = ["experiment", "delay", "--reduced", "--seeds", "1", "--out", str(tmp_path), *flags]
    assert ispace_cli.main(argv) == ispace_cli.EXIT_BAD_INPUT
    assert message in capsys.readouterr().err


def test_a_scheduler_that_does_not_answer_is_a_one_line_error(
    monkeypatch: pytest.MonkeyPatch,
) -> None:
    import experiments.executors

    monkeypatch.setattr(experiments.executors, "CONNECT_TIMEOUT_S", 2.0)
    with (
        pytest.raises(ispace_cli.IspaceError, match="no Dask scheduler answers"),
        open_executor("dask", scheduler="tcp://127.0.0.1:9"),
    ):
        pass
