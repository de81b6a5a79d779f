"""Harmonic field solvers compared in one run: time and guidance success per map.

    python -m bench.hpf [--repeat 5] [--maps NAME,...] [--max-starts 30000]

Ours is timed twice: cold (factorize the map, then solve the goal) and warm (another
goal on a map already factorized: what the server pays per goal). The baselines are
``scipy.sparse.linalg.spsolve`` on the Dirichlet system, pyamg's smoothed aggregation,
and the paper's phi-form SOR. Every field is judged by the same guidance code: the
fraction of start cells connected to the goal whose delta-L = 1 streamline reaches it.
"""

from __future__ import annotations

import argparse
import statistics
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
import scipy.sparse.linalg as spla

from bench.maps import BenchMap, all_maps
from server.planning.hpf import HarmonicField, LaplaceMap
from server.planning.laplace import dirichlet_system
from server.planning.sor import sor_phi

FloatGrid = npt.NDArray[np.float64]
Solver = Callable[[BenchMap], FloatGrid]


@dataclass
class Row:
    map: str
    cells: int
    solver: str
    ms: float | None
    success: float | None
    note: str = ""


def linear_to_log(bm: BenchMap, u_inner: FloatGrid, cells: npt.NDArray[np.int64]) -> FloatGrid:
    log_u = np.full(bm.free.size, -np.inf)
    with np.errstate(divide="ignore", invalid="ignore"):
        log_u[cells] = np.where(u_inner > 0, np.log(np.maximum(u_inner, 1e-320)), -np.inf)
    log_u = log_u.reshape(bm.free.shape)
    log_u[bm.goal] = 0.0
    return log_u


def spsolve_field(bm: BenchMap) -> FloatGrid:
    A, b, index = dirichlet_system(bm.free, bm.goal)
    return linear_to_log(bm, spla.spsolve(A, b), index.cells)


def pyamg_field(bm: BenchMap) -> FloatGrid:
    import pyamg

    A, b, index = dirichlet_system(bm.free, bm.goal)
    ml = pyamg.smoothed_aggregation_solver(A.tocsr())
    return linear_to_log(bm, ml.solve(b, tol=1e-12, maxiter=500), index.cells)


def sor_field(bm: BenchMap) -> FloatGrid:
    cells = int(bm.free.sum())
    log_u, _ = sor_phi(bm.free, bm.goal, max_sweeps=max(200, min(20000, int(3e9 / cells))))
    return log_u


def timed(fn: Callable[[], object], repeat: int) -> tuple[float, object]:
    times, out = [], None
    for _ in range(repeat):
        t0 = time.perf_counter()
        out = fn()
        times.append(time.perf_counter() - t0)
    return 1e3 * statistics.median(times), out


def success(bm: BenchMap, log_u: FloatGrid, starts: npt.NDArray[np.int64]) -> float:
    outcomes = HarmonicField(bm.free, bm.goal, log_u).outcomes(starts)
    return sum(o == "reached" for o in outcomes) / len(outcomes)


def bench_map(bm: BenchMap, args: argparse.Namespace) -> list[Row]:
    cells = int(bm.free.sum())
    cold_ms, field = timed(lambda: LaplaceMap(bm.free).field(bm.goal), args.repeat)
    assert isinstance(field, HarmonicField)
    prepared = LaplaceMap(bm.free)
    warm_ms, _ = timed(lambda: prepared.field(bm.goal), args.repeat)
    starts = np.argwhere(field.reachable)
    note = ""
    if len(starts) > args.max_starts:
        rng = np.random.default_rng(0)
        starts = starts[np.sort(rng.choice(len(starts), args.max_starts, replace=False))]
        note = f"{args.max_starts} sampled starts"
    ours = success(bm, field.log_u, starts)
    rows = [
        Row(bm.name, cells, "ours, cold", cold_ms, ours, f"{field.levels} scale level(s)"),
        Row(bm.name, cells, "ours, warm", warm_ms, ours, "factorization reused"),
    ]
    baselines: list[tuple[str, Solver, int]] = [
        ("spsolve", spsolve_field, args.max_spsolve_cells),
        ("pyamg", pyamg_field, args.max_spsolve_cells * 4),
        ("sor-phi", sor_field, args.max_sor_cells),
    ]
    for name, solve, limit in baselines:
        if args.only_ours or cells > limit:
            rows.append(Row(bm.name, cells, name, None, None, f"skipped above {limit} cells"))
            continue
        reps = args.repeat if name != "sor-phi" else 1
        ms, log_u = timed(lambda solve=solve: solve(bm), reps)  # type: ignore[misc]
        assert isinstance(log_u, np.ndarray)
        rows.append(Row(bm.name, cells, name, ms, success(bm, log_u, starts), note))
    rows[0].note = "; ".join(filter(None, [rows[0].note, note]))
    return rows


def table(rows: list[Row]) -> str:
    ref = {r.map: r.ms for r in rows if r.solver == "spsolve" and r.ms is not None}
    out = [
        "| map | free cells | solver | time (ms) | spsolve / this | guidance success | note |",
        "|---|---:|---|---:|---:|---:|---|",
    ]
    for r in rows:
        ms = f"{r.ms:.1f}" if r.ms is not None else "-"
        ratio = f"{ref[r.map] / r.ms:.1f}x" if r.ms and r.map in ref else "-"
        succ = f"{100 * r.success:.2f} %" if r.success is not None else "-"
        out.append(f"| {r.map} | {r.cells} | {r.solver} | {ms} | {ratio} | {succ} | {r.note} |")
    return "\n".join(out)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--repeat", type=int, default=5)
    p.add_argument("--maps", help="comma-separated names to run (default: all)")
    p.add_argument("--max-starts", type=int, default=30000)
    p.add_argument("--max-spsolve-cells", type=int, default=250_000)
    p.add_argument("--max-sor-cells", type=int, default=250_000)
    p.add_argument("--only-ours", action="store_true")
    args = p.parse_args()
    wanted = set(args.maps.split(",")) if args.maps else None
    # Compile the guidance code once, so no timing includes numba's JIT.
    LaplaceMap(np.ones((4, 4), bool)).field((0, 0)).outcomes(np.array([[3, 3]]))
    rows: list[Row] = []
    for bm in all_maps():
        if wanted and bm.name not in wanted:
            continue
        new = bench_map(bm, args)
        rows += new
        for r in new:
            ms = r.ms if r.ms is not None else float("nan")
            ok = r.success if r.success is not None else float("nan")
            print(f"  {r.map:28s} {r.solver:11s} {ms:10.1f} ms  success {ok:.4f}", flush=True)
    print()
    print(table(rows))
    ws = {r.map: r for r in rows if r.solver == "ours, cold"}
    if "workspace-320x240" in ws and "workspace-1280x960" in ws:
        a, b = ws["workspace-320x240"], ws["workspace-1280x960"]
        assert a.ms and b.ms
        nlogn = (b.cells * np.log(b.cells)) / (a.cells * np.log(a.cells))
        print(
            f"\nscaling 320x240 -> 1280x960: time x{b.ms / a.ms:.1f}, "
            f"cells x{b.cells / a.cells:.1f}, n log n x{nlogn:.1f}"
        )


if __name__ == "__main__":
    main()
