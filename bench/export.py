"""Exporting a long stored run while the server drives a UGV: the server's memory, its
/healthz latency, the gaps in the run going on, and the CLI export's memory.

    python -m bench.export [--steps 1000000] [--json]

Starts the real system as processes (server, one UGV, the camera; the built-in main
scene), then writes one ended run of ``--steps`` control steps into the server's run
store through the store's own API (``RunStore.add_sample``, as the server stores them,
with a map and an ideal path), from this process, while the server is idle. Then:

1. It sets a goal, and drives the UGV to it and back while the rest goes on: a run
   going on, stored by the server.
2. For ``--baseline-seconds`` (30) it GETs ``/healthz`` at about 20 requests/s: the
   baseline, on the same server, client and machine. Then, while a second client
   downloads ``GET /api/runs/ID?format=mcap`` (to a file), it goes on: the latency
   during the export, and how many replies took longer than the UGV's 0.5 s watchdog.
3. The server's peak RSS (``VmHWM`` in ``/proc/PID/status``) before the export (the
   baseline) and after it; the gaps between consecutive stored samples of the runs
   going on (a control step a frame, 1/15 s), before the export began (the baseline)
   and while it went on: the largest, the 99th percentile, and how many were longer
   than the watchdog.
4. ``ispace runs export ID --mcap FILE --db DB`` as a child process: its peak RSS
   (``ru_maxrss`` from ``wait4``) and time, beside the same command on a run of one step
   (the baseline: the same modules, no data).

It prints the figures (``--json``: one object). It asserts no target: on a shared
machine the figures move with its load; compare runs side by side (docs/benchmarks.md).
"""

from __future__ import annotations

import argparse
import json
import os
import subprocess
import sys
import tempfile
import threading
import time
from pathlib import Path
from typing import Any

import httpx
import numpy as np

from camera_sim.scenes import scene_by_name
from experiments.catalog import MAIN_SCENE
from experiments.launcher import LocalSystem
from server.actions import SampleRecord
from server.nav_states import ACTIVE_STATES, NavState
from server.store import MAP, PLAN, RunStore, pack_map, pack_path

RATE_HZ = 20.0  # /healthz requests per second
WATCHDOG_S = 0.5  # the UGV stops when no command came for this long
FILL_BATCH = 20_000  # samples buffered between commits while filling
STEP_S = 1 / 15  # the camera's frame period: a control step per frame
SETTLE_S = 3.0  # of driving before the baseline (the goal's planning is behind)
GOING_ON = {str(s) for s in ACTIVE_STATES | {NavState.BLOCKED, NavState.YIELDING}}


def fill(db: Path, steps: int) -> tuple[int, int]:
    """One ended run of ``steps`` control steps (and one of a single step, the CLI's
    baseline) written through the store's API: (big run id, small run id)."""
    store = RunStore(db, flush_interval_s=3600)  # flushed here, in batches
    try:
        ids = []
        for n in (steps, 1):
            run_id = store.start_run("ugv1", (3.0, 1.0), (0.5, 1.0, 0.0))
            t0 = time.time() - n * STEP_S - 10
            obstacles = np.zeros((240, 320), bool)
            obstacles[100:140, 150:170] = True
            store.add_run_data(run_id, MAP, t0, pack_map(obstacles, ~obstacles, 4.0 / 320))
            path = np.column_stack((np.linspace(0.5, 3.0, 400), np.ones(400)))
            store.add_run_data(run_id, PLAN, t0, pack_path(path))
            for k in range(n):
                t = t0 + k * STEP_S
                store.add_sample(
                    SampleRecord(
                        run_id=run_id,
                        t=t,
                        seq=k + 1,
                        t_capture=t - 0.03,
                        est_x=0.5 + 1e-6 * k,
                        est_y=1.0 + 1e-7 * k,
                        est_theta=1e-5 * k,
                        linear_x=0.2,
                        angular_z=0.01,
                        gain=0.97,
                        state="navigating",
                        camera_latency_s=0.021,
                        processing_s=0.004,
                        loop_delay_s=0.05,
                        rtt_s=0.02,
                        true_x=0.5 + 1e-6 * k + 0.003,
                        true_y=1.001,
                        true_theta=1e-5 * k,
                        ref_x=0.9 + 1e-6 * k,
                        ref_y=1.0,
                    )
                )
                if k % FILL_BATCH == FILL_BATCH - 1:
                    store.flush()
            store.end_run(run_id, "arrived", {"samples": n}, ended_at=t0 + n * STEP_S)
            ids.append(run_id)
        return ids[0], ids[1]
    finally:
        store.close()


def vm_hwm_mb(pid: int) -> float:
    """The peak resident set of process ``pid`` so far (Linux), MB."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM:"):
            return int(line.split()[1]) / 1024
    raise RuntimeError(f"no VmHWM for process {pid}")


def reset_hwm(pid: int) -> bool:
    """Reset the peak RSS of ``pid`` to its current RSS (Linux >= 4.0: writing 5 to
    clear_refs); False where that is not allowed."""
    try:
        Path(f"/proc/{pid}/clear_refs").write_text("5")
    except OSError:
        return False
    return True


class Prober(threading.Thread):
    """GET /healthz about RATE_HZ times a second; each latency (ms) with its start."""

    def __init__(self, base: str) -> None:
        super().__init__(daemon=True)
        self.base = base
        self.samples: list[tuple[float, float]] = []  # (monotonic start, ms)
        self.failed = 0
        self.stop = threading.Event()

    def run(self) -> None:
        with httpx.Client(base_url=self.base, timeout=10, trust_env=False) as http:
            period = 1 / RATE_HZ
            start = time.monotonic()
            k = 0
            while not self.stop.is_set():
                pause = start + k * period - time.monotonic()
                if pause > 0:
                    time.sleep(pause)
                k += 1
                t0 = time.monotonic()
                try:
                    ok = http.get("/healthz").status_code == 200
                except httpx.HTTPError:
                    ok = False
                if ok:
                    self.samples.append((t0, 1e3 * (time.monotonic() - t0)))
                else:
                    self.failed += 1

    def between(self, t0: float, t1: float) -> list[float]:
        return [ms for t, ms in self.samples if t0 <= t < t1]


class Driver(threading.Thread):
    """Keeps a run going: the goal, and back to the start once there, until stopped."""

    def __init__(self, system: LocalSystem) -> None:
        super().__init__(daemon=True)
        self.system = system
        self.runs: list[int] = []
        self.stop = threading.Event()

    def run(self) -> None:
        scene = self.system.scene
        ends = [scene.goal_xy, (scene.start[0], scene.start[1])]
        with self.system.client() as http:
            k = 0
            while not self.stop.is_set():
                state = http.get("/api/ugvs/ugv1").json()["state"]
                if not self.runs or state not in GOING_ON:
                    x, y = ends[k % 2]
                    r = http.post("/api/ugvs/ugv1/goal", json={"x": x, "y": y})
                    if r.status_code == 202:
                        self.runs.append(int(r.json()["run_id"]))
                        k += 1
                self.stop.wait(0.25)


def sample_gaps(
    db: Path, runs: list[int], t0: float, t1: float, t2: float
) -> tuple[list[float], list[float]]:
    """The gaps (s) between consecutive samples of ``runs`` that end from ``t0`` to
    ``t1`` (Unix s: the baseline), and from ``t1`` to ``t2`` (the export)."""
    store = RunStore(db, flush_interval_s=3600)
    try:
        before: list[float] = []
        during: list[float] = []
        for run_id in runs:
            t = np.array([s["t"] for s in store.samples(run_id)])
            if t.size < 2:
                continue
            gaps, ends = np.diff(t), t[1:]
            before += gaps[(ends >= t0) & (ends < t1)].tolist()
            during += gaps[(ends >= t1) & (ends < t2)].tolist()
        return before, during
    finally:
        store.close()


def gap_stats(gaps: list[float]) -> dict[str, float]:
    if not gaps:
        return {"n": 0}
    return {
        "n": len(gaps),
        "p99_s": round(float(np.percentile(gaps, 99)), 3),
        "max_s": round(max(gaps), 3),
        "over_watchdog": sum(g > WATCHDOG_S for g in gaps),
    }


def cli_export(db: Path, run_id: int, out: Path) -> dict[str, float]:
    """``ispace runs export`` as a child: its peak RSS (MB), time (s) and exit status."""
    t0 = time.monotonic()
    args = ["runs", "export", str(run_id), "--mcap", str(out), "--db", str(db)]
    proc = subprocess.Popen([sys.executable, "-m", "ispace_cli", *args])
    _, status, usage = os.wait4(proc.pid, 0)
    proc.returncode = os.waitstatus_to_exitcode(status)
    return {
        "peak_rss_mb": round(usage.ru_maxrss / 1024, 1),
        "seconds": round(time.monotonic() - t0, 2),
        "exit": proc.returncode,
        "bytes": out.stat().st_size if out.exists() else 0,
    }


def stats(values: list[float]) -> dict[str, float]:
    if not values:
        return {"n": 0}
    p50, p99 = np.percentile(values, [50, 99])
    return {
        "n": len(values),
        "p50_ms": round(float(p50), 2),
        "p99_ms": round(float(p99), 2),
        "max_ms": round(max(values), 2),
        "over_watchdog": sum(ms > 1e3 * WATCHDOG_S for ms in values),
    }


def measure(steps: int, baseline_s: float) -> dict[str, Any]:
    scene = scene_by_name(MAIN_SCENE)
    system = LocalSystem(scene, prefix="ispace-bench-export-")
    db = system.work / "runs.sqlite3"
    out: dict[str, Any] = {"steps": steps}
    try:
        with system.client() as http:
            system.prepare(http)
        server_pid = system.children.procs[0].pid
        t0 = time.monotonic()
        big, small = fill(db, steps)
        out["fill_s"] = round(time.monotonic() - t0, 1)
        files = [db, db.with_name(db.name + "-wal")]
        out["db_mb"] = round(sum(f.stat().st_size for f in files if f.exists()) / 2**20, 1)
        driver = Driver(system)
        driver.start()
        prober = Prober(system.base)
        while not driver.runs:
            time.sleep(0.1)
        time.sleep(SETTLE_S)
        out["hwm_reset"] = reset_hwm(server_pid)
        out["server_rss_before_mb"] = round(vm_hwm_mb(server_pid), 1)
        prober.start()
        time.sleep(baseline_s)
        export_t0, export_unix = time.monotonic(), time.time()
        mcap = system.work / "http.mcap"
        with (
            httpx.Client(base_url=system.base, timeout=600, trust_env=False) as http,
            http.stream("GET", f"/api/runs/{big}?format=mcap", headers=system.auth) as r,
            mcap.open("wb") as f,
        ):
            out["http_status"] = r.status_code
            for chunk in r.iter_bytes():
                f.write(chunk)
        export_t1 = time.monotonic()
        prober.stop.set()
        driver.stop.set()
        prober.join()
        driver.join()
        out["http_export_s"] = round(export_t1 - export_t0, 2)
        out["http_bytes"] = mcap.stat().st_size
        out["server_rss_after_mb"] = round(vm_hwm_mb(server_pid), 1)
        out["baseline_s"] = baseline_s
        out["healthz_before"] = stats(prober.between(export_t0 - baseline_s, export_t0))
        out["healthz_during"] = stats(prober.between(export_t0, export_t1))
        out["healthz_failed"] = prober.failed
        before, during = sample_gaps(
            db, driver.runs, export_unix - baseline_s, export_unix, time.time()
        )
        out["gaps_before"] = gap_stats(before)
        out["gaps_during"] = gap_stats(during)
        out["live_runs"] = len(driver.runs)
    finally:
        system.stop()
    with tempfile.TemporaryDirectory(prefix="ispace-bench-export-") as tmp:
        out["cli_small"] = cli_export(db, small, Path(tmp) / "small.mcap")
        out["cli_big"] = cli_export(db, big, Path(tmp) / "big.mcap")
    return out


def print_figures(f: dict[str, Any]) -> None:
    print(
        f"one stored run of {f['steps']} control steps (store {f['db_mb']} MB, filled in "
        f"{f['fill_s']} s), exported while the server drives a UGV ({f['live_runs']} runs)\n"
    )
    print(
        f"GET /api/runs/ID?format=mcap: status {f['http_status']}, {f['http_bytes']} bytes "
        f"in {f['http_export_s']} s"
    )
    print(
        f"server peak RSS: {f['server_rss_before_mb']} MB before the export, "
        f"{f['server_rss_after_mb']} MB after (+"
        f"{f['server_rss_after_mb'] - f['server_rss_before_mb']:.1f} MB)"
        + ("" if f["hwm_reset"] else " [peak not reset: includes start-up]")
    )
    print(f"\n| /healthz | requests | p50 (ms) | p99 (ms) | max (ms) | > {WATCHDOG_S} s |")
    print("|---|---:|---:|---:|---:|---:|")
    for name in ("before", "during"):
        s = f[f"healthz_{name}"]
        row = f"| {name} the export | {s['n']} |"
        row += (
            " - | - | - | - |"
            if not s["n"]
            else f" {s['p50_ms']} | {s['p99_ms']} | {s['max_ms']} | {s['over_watchdog']} |"
        )
        print(row)
    print(f"({f['healthz_failed']} failed; the baseline: {f['baseline_s']:.0f} s before)")
    print(
        f"\n| the runs going on: gaps between samples | gaps | p99 (s) | max (s) "
        f"| > {WATCHDOG_S} s |"
    )
    print("|---|---:|---:|---:|---:|")
    for name in ("before", "during"):
        g = f[f"gaps_{name}"]
        row = f"| {name} the export | {g['n']} |"
        row += (
            " - | - | - |"
            if not g["n"]
            else f" {g['p99_s']} | {g['max_s']} | {g['over_watchdog']} |"
        )
        print(row)
    print("\n| ispace runs export --mcap | exit | peak RSS (MB) | time (s) | bytes |")
    print("|---|---:|---:|---:|---:|")
    for name, label in (("cli_small", "1 step (baseline)"), ("cli_big", f"{f['steps']} steps")):
        c = f[name]
        print(f"| {label} | {c['exit']} | {c['peak_rss_mb']} | {c['seconds']} | {c['bytes']} |")


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--steps", type=int, default=1_000_000, help="the run's control steps")
    p.add_argument(
        "--baseline-seconds", type=float, default=30.0, help="of /healthz before the export"
    )
    p.add_argument("--json", action="store_true", help="print one JSON object instead")
    args = p.parse_args()
    if args.steps < 1:
        p.error("--steps must be >= 1")
    if args.baseline_seconds <= 0:
        p.error("--baseline-seconds must be > 0")
    result = measure(args.steps, args.baseline_seconds)
    if args.json:
        print(json.dumps(result))
    else:
        print_figures(result)


if __name__ == "__main__":
    main()
