"""Where a sweep's runs execute: in this process, a local process pool, or Dask.

:func:`experiments.runner.run_specs` takes any ``concurrent.futures.Executor``; the
commands that sweep (``ispace experiment``, ``ispace calibrate-gsm``) choose one with the
same flags, which :func:`add_executor_arguments` adds and :func:`open_executor` turns
into an executor, closing whatever it started when the sweep ends:

- ``process`` (the default): a ``ProcessPoolExecutor`` of ``--workers`` processes;
- ``serial``: each run in this process, one after the other, so that a debugger or a
  profiler sees it (nothing is pickled either);
- ``dask``: ``dask.distributed``, on a ``LocalCluster`` of ``--workers`` processes of one
  thread each, or on the running cluster whose scheduler ``--scheduler`` names.

Only :class:`~experiments.runner.RunSpec` objects (plain data) and the name of
:func:`~experiments.runner.execute` travel to a worker, and only the rows come back, so a
run is the same computation wherever it happens: virtual time makes it deterministic,
and ``run_specs`` puts the rows back in the order of the specs.

Numba compiles a kernel once per process, on its first call (from the on-disk cache,
``cache=True``, when it holds one). A Dask worker is a long-lived process, so before the
sweep every worker runs :func:`warm_up`, which calls every kernel a run uses; no run
then waits for the compiler, whichever worker it lands on.

``distributed`` is imported only when ``dask`` is chosen: it costs over a second.
"""

from __future__ import annotations

import argparse
import os
import sys
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Executor, Future, ProcessPoolExecutor
from contextlib import ExitStack, contextmanager
from dataclasses import dataclass
from typing import TYPE_CHECKING, Any, ParamSpec, TypeVar

from shared.errors import InvalidParameter

if TYPE_CHECKING:
    from distributed import Client

    from experiments.runner import RunSpec

EXECUTORS = ("process", "serial", "dask")
DEFAULT_EXECUTOR = "process"
# How long to wait for a given scheduler to answer, and for it to have a worker.
CONNECT_TIMEOUT_S = 30.0
# The packages whose numba kernels the runs call.
OUR_PACKAGES = ("shared", "server", "ugv_client", "camera_sim", "experiments")

# The columns that time the machine, not the run: they differ between any two sweeps,
# while every other column is the same wherever and in whatever order the runs execute.
WALL_CLOCK_COLUMNS = ("control_us_per_cycle", "wall_s", "replan_p95_ms")

P = ParamSpec("P")
T = TypeVar("T")


def add_executor_arguments(parser: argparse.ArgumentParser) -> None:
    """Add ``--executor`` and ``--scheduler`` to a sweeping command's parser. The
    command keeps its own ``--workers``, which the process pool and a LocalCluster use."""
    parser.add_argument(
        "--executor",
        choices=EXECUTORS,
        default=DEFAULT_EXECUTOR,
        help="where the runs execute: a local process pool (default), this process one "
        "run after another (serial, for debugging), or dask.distributed (a LocalCluster "
        "of --workers processes, or the cluster of --scheduler); the rows are the same",
    )
    parser.add_argument(
        "--scheduler",
        metavar="tcp://HOST:PORT",
        default=None,
        help="with --executor dask: the scheduler of a running Dask cluster whose workers "
        "have this package installed, at the same commit (default: start a LocalCluster of "
        "--workers processes; with --scheduler, --workers is not used)",
    )


class SerialExecutor(Executor):
    """Runs each call when it is submitted, in this process: a breakpoint, a profiler or
    a traceback sees the run itself, and nothing is pickled."""

    def submit(self, fn: Callable[P, T], /, *args: P.args, **kwargs: P.kwargs) -> Future[T]:
        future: Future[T] = Future()
        try:
            future.set_result(fn(*args, **kwargs))
        except Exception as exc:  # delivered by future.result(), as a pool would
            future.set_exception(exc)
        return future


@contextmanager
def open_executor(
    kind: str = DEFAULT_EXECUTOR,
    workers: int = 2,
    scheduler: str | None = None,
    warm: bool = True,
) -> Iterator[Executor]:
    """The executor of ``kind`` (one of :data:`EXECUTORS`) for one sweep; on leaving,
    it is shut down, and a LocalCluster it started is closed with its processes (a
    cluster named by ``scheduler`` is left running: only our client disconnects).

    With ``dask``, every worker first runs :func:`warm_up` unless ``warm`` is False
    (bench/sweep.py turns it off to show what it saves)."""
    if kind not in EXECUTORS:
        raise InvalidParameter(f"unknown executor {kind!r}; choose one of {', '.join(EXECUTORS)}")
    if workers < 1:
        raise InvalidParameter("--workers must be at least 1")
    if scheduler is not None and kind != "dask":
        raise InvalidParameter("--scheduler goes with --executor dask")
    if kind == "serial":
        yield SerialExecutor()
    elif kind == "process":
        pool = ProcessPoolExecutor(max_workers=workers)
        try:
            yield pool
        finally:
            pool.shutdown(wait=True, cancel_futures=True)
    else:
        with dask_client(workers, scheduler) as client:
            if warm:
                warm_workers(client)
            # pure=False: two equal specs are two runs, not one task computed once.
            executor = client.get_executor(pure=False)  # type: ignore[no-untyped-call]
            try:
                yield executor
            finally:
                executor.shutdown(wait=False)


@contextmanager
def dask_client(workers: int = 2, scheduler: str | None = None) -> Iterator[Client]:
    """A Dask client: of a new LocalCluster of ``workers`` processes of one thread each
    (the runs are Python, held by the GIL: threads would share one core), on loopback
    and without a dashboard, so that it binds no fixed port; or of the running cluster
    whose scheduler is ``scheduler``. What this starts is closed on leaving."""
    from distributed import Client, LocalCluster

    with ExitStack() as stack:
        if scheduler is None:
            cluster = stack.enter_context(
                LocalCluster(  # type: ignore[no-untyped-call]
                    n_workers=workers,
                    threads_per_worker=1,
                    processes=True,
                    host="127.0.0.1",
                    dashboard_address=None,
                )
            )
            client = stack.enter_context(Client(cluster))  # type: ignore[no-untyped-call]
        else:
            try:
                client = stack.enter_context(
                    Client(scheduler, timeout=CONNECT_TIMEOUT_S)  # type: ignore[no-untyped-call]
                )
            except (OSError, ValueError) as exc:  # refused, timed out, or a bad address
                raise InvalidParameter(
                    f"--scheduler {scheduler}: no Dask scheduler answers there ({exc})"
                ) from exc
            try:
                client.wait_for_workers(1, timeout=CONNECT_TIMEOUT_S)
            except TimeoutError as exc:
                raise InvalidParameter(
                    f"--scheduler {scheduler}: the cluster has no worker after "
                    f"{CONNECT_TIMEOUT_S:.0f} s; start one with `dask worker {scheduler}`"
                ) from exc
        yield client


@dataclass(frozen=True)
class WorkerRun:
    """What one call did on the process that ran it: for checking that kernels are
    compiled once per worker, and for timing a worker's first run against its later ones."""

    pid: int
    started: float  # time.perf_counter() at the start: orders one process's calls
    seconds: float
    new_kernels: int  # numba kernels made ready during the call: compiled or loaded
    compiled: int  # of which compiled, not found in numba's on-disk cache
    row: dict[str, Any]


def numba_kernels() -> tuple[int, int]:
    """How many numba kernels (dispatcher x signature) of our packages this process has
    made ready so far, and how many of them it had to compile (the rest were loaded
    from numba's on-disk cache)."""
    if "numba" not in sys.modules:
        return 0, 0
    from numba.core.registry import CPUDispatcher

    ready = compiled = 0
    for name, module in list(sys.modules.items()):
        if module is None or name.split(".")[0] not in OUR_PACKAGES:
            continue
        for value in list(vars(module).values()):
            if isinstance(value, CPUDispatcher):
                ready += len(value.overloads)
                compiled += sum(value.stats.cache_misses.values())
    return ready, compiled


def _traced(call: Callable[[], dict[str, Any]]) -> WorkerRun:
    t0 = time.perf_counter()
    ready, compiled = numba_kernels()
    row = call()
    ready_after, compiled_after = numba_kernels()
    return WorkerRun(
        os.getpid(),
        t0,
        time.perf_counter() - t0,
        ready_after - ready,
        compiled_after - compiled,
        row,
    )


def warm_up() -> WorkerRun:
    """Import the runs' modules and call every numba kernel a run uses, once, in this
    process: the live re-solve's kernels (``compile_kernels``, as the server does at
    start) and a one-second run with the GSM and prediction on (guidance, roll-out).
    Every experiment in the catalog then loads no further kernel (checked by
    tests/experiments/test_dask.py on the runs it makes)."""

    def call() -> dict[str, Any]:
        from experiments.runner import RunSpec, execute
        from server.planning.live import compile_kernels

        compile_kernels()
        return execute(
            RunSpec("warm-up", "several-boxes", max_time_s=1.0, gsm="gsm+predict", jitter_s=0.05)
        )

    return _traced(call)


def execute_traced(spec: RunSpec) -> WorkerRun:
    """:func:`~experiments.runner.execute`, with the process, the time and the kernels
    it took: what bench/sweep.py and the tests submit instead of ``execute``."""
    from experiments.runner import execute

    return _traced(lambda: execute(spec))


def warm_workers(client: Client) -> list[WorkerRun]:
    """Run :func:`warm_up` once on every worker the cluster has now, as a task pinned
    to it (in the worker's thread, not its event loop, which keeps answering the
    scheduler meanwhile). A worker that joins later warms up on its first run."""
    futures = [
        client.submit(warm_up, workers=[address], allow_other_workers=False, pure=False)
        for address in client.nthreads()  # type: ignore[no-untyped-call]
    ]
    runs: list[WorkerRun] = client.gather(futures)  # type: ignore[no-untyped-call]
    return runs
