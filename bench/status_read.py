"""Latency of reading a UGV's status while a fleet drives, beside a route that reads nothing.

    python -m bench.status_read [--seconds 15] [--ugvs 4] [--json]

Starts the real system as processes, as ``bench.loop_latency --ugvs N`` does: the server,
N UGV processes and one camera in the built-in ``fleet-swap`` scene (640 x 480, a marker
each), uploads the empty workspace, sets every UGV's goal (the corners swap) and waits
until the fleet is moving. Then, for ``--seconds``, one ``httpx.Client`` alternates

* ``GET /api/ugvs/ugv1`` (with the token, as every /api route needs): the status, which
  the server assembles from the UGV's link while the control loop runs; and
* ``GET /healthz``: a route that reads nothing, the baseline of the same server, client
  and machine at the same moments,

at about 20 requests/s each, and prints p50, p95, p99 and max of each (ms, client side,
request sent to response read) and the ratio of the p99s (status / healthz). ``--json``
prints one JSON object with the same figures instead. It asserts no target: on a
shared machine the figures move with its load; compare runs side by side.
"""

from __future__ import annotations

import argparse
import json
import time
from typing import Any

import httpx
import numpy as np

from camera_sim.scenes import builtin_scenario, scene_from_scenario
from experiments.launcher import LocalSystem, UGVLaunch, fleet_of

SCENE = "fleet-swap"
STATUS_ID = "ugv1"
RATE_HZ = 20.0  # requests per second of each route
WARMUP = 5  # requests of each route discarded first (the connection, the first replies)
MOVING_TIMEOUT_S = 60.0


def _moving(http: httpx.Client, auth: dict[str, str], ids: list[str]) -> bool:
    """Whether every UGV is under way (navigating, or yielding to another) and one at
    least is seen moving."""
    listed = {u["id"]: u for u in http.get("/api/ugvs", headers=auth).json()["ugvs"]}
    states = [listed[i]["state"] for i in ids if i in listed]
    speeds = [listed[i].get("speed_mps") or 0.0 for i in ids if i in listed]
    return (
        len(states) == len(ids)
        and all(s in ("navigating", "yielding") for s in states)
        and max(speeds) > 0.02
    )


def _states(http: httpx.Client, auth: dict[str, str]) -> dict[str, str]:
    return {u["id"]: u["state"] for u in http.get("/api/ugvs", headers=auth).json()["ugvs"]}


def measure(seconds: float, n: int) -> dict[str, Any]:
    """One run: the fleet of ``n`` started and driving, then ``seconds`` of alternated
    reads. The latencies (ms) of each route, the requests that failed, and the UGVs'
    states when the reads began and ended."""
    spec = builtin_scenario(SCENE)
    spec = spec.model_copy(update={"ugvs": spec.ugvs[:n]})
    ugvs = [UGVLaunch(u.ugv_id, u.start, k) for k, u in enumerate(fleet_of(spec))]
    system = LocalSystem(scene_from_scenario(spec), prefix="ispace-bench-", ugvs=ugvs)
    ids = [u.id for u in spec.ugvs]
    status_ms: list[float] = []
    healthz_ms: list[float] = []
    failed = 0
    before: dict[str, str] = {}
    after: dict[str, str] = {}
    try:
        with system.client() as setup:
            system.prepare(setup)
            for entry in spec.ugvs:
                r = setup.post(
                    f"/api/ugvs/{entry.id}/goal", json={"x": entry.goal[0], "y": entry.goal[1]}
                )
                r.raise_for_status()
            deadline = time.monotonic() + MOVING_TIMEOUT_S
            while not _moving(setup, system.auth, ids):
                if time.monotonic() > deadline:
                    raise RuntimeError(f"the fleet was not moving {MOVING_TIMEOUT_S:.0f} s on")
                time.sleep(0.1)
        # One client for both routes, without default headers: only the status read
        # carries the token, as a dashboard's would; /healthz is open.
        with httpx.Client(base_url=system.base, timeout=10, trust_env=False) as http:
            before = _states(http, system.auth)
            routes: list[tuple[str, dict[str, str], list[float]]] = [
                (f"/api/ugvs/{STATUS_ID}", system.auth, status_ms),
                ("/healthz", {}, healthz_ms),
            ]
            period = 1.0 / (2 * RATE_HZ)  # the two routes alternate
            counts = [0, 0]
            start = time.perf_counter()
            end = start + seconds
            k = 0
            while True:
                slot = start + k * period
                if slot >= end:
                    break
                pause = slot - time.perf_counter()
                if pause > 0:
                    time.sleep(pause)
                which = k % 2
                path, headers, into = routes[which]
                t0 = time.perf_counter()
                try:
                    r = http.get(path, headers=headers)
                    r.read()
                    ok = r.status_code == 200
                except httpx.HTTPError:
                    ok = False
                elapsed_ms = 1e3 * (time.perf_counter() - t0)
                counts[which] += 1
                if not ok:
                    failed += 1
                elif counts[which] > WARMUP:
                    into.append(elapsed_ms)
                k += 1
            after = _states(http, system.auth)
    finally:
        system.stop()
    return {
        "status_ms": status_ms,
        "healthz_ms": healthz_ms,
        "failed": failed,
        "before": before,
        "after": after,
    }


def figures(seconds: float, n: int, run: dict[str, Any]) -> dict[str, Any]:
    """The summary of a run: p50, p95, p99, max (ms) and count of each route, and the
    ratio of the p99s."""
    out: dict[str, Any] = {"ugvs": n, "seconds": seconds, "scene": SCENE}
    for name in ("status", "healthz"):
        values = np.array(run[f"{name}_ms"])
        if values.size == 0:
            raise RuntimeError(f"no successful {name} reads")
        p50, p95, p99 = np.percentile(values, [50, 95, 99])
        out[f"{name}_n"] = int(values.size)
        out[f"{name}_p50_ms"] = round(float(p50), 3)
        out[f"{name}_p95_ms"] = round(float(p95), 3)
        out[f"{name}_p99_ms"] = round(float(p99), 3)
        out[f"{name}_max_ms"] = round(float(values.max()), 3)
    out["p99_ratio"] = round(out["status_p99_ms"] / out["healthz_p99_ms"], 3)
    out["failed"] = run["failed"]
    out["states_before"] = run["before"]
    out["states_after"] = run["after"]
    return out


def print_table(f: dict[str, Any]) -> None:
    before = ", ".join(f"{k} {v}" for k, v in f["states_before"].items())
    after = ", ".join(f"{k} {v}" for k, v in f["states_after"].items())
    print(
        f"{f['scene']} at 640 x 480, 15 fps, {f['ugvs']} UGVs driving; {f['seconds']:.0f} s of "
        f"GET /api/ugvs/{STATUS_ID} and GET /healthz alternated, ~{RATE_HZ:.0f}/s each "
        f"({f['failed']} failed)\n"
        f"UGVs when the reads began: {before}\nand when they ended: {after}\n"
    )
    print("| route | requests | p50 (ms) | p95 (ms) | p99 (ms) | max (ms) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, route in (("status", f"GET /api/ugvs/{STATUS_ID}"), ("healthz", "GET /healthz")):
        print(
            f"| {route} | {f[f'{name}_n']} | {f[f'{name}_p50_ms']:.2f} "
            f"| {f[f'{name}_p95_ms']:.2f} | {f[f'{name}_p99_ms']:.2f} "
            f"| {f[f'{name}_max_ms']:.2f} |"
        )
    print(f"\np99 ratio (status / healthz): {f['p99_ratio']:.2f}")


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--seconds", type=float, default=15.0, help="reading time (default 15)")
    p.add_argument("--ugvs", type=int, default=4, help="UGVs in the fleet (default 4)")
    p.add_argument("--json", action="store_true", help="print one JSON object instead")
    args = p.parse_args()
    most = len(builtin_scenario(SCENE).ugvs)
    if not 1 <= args.ugvs <= most:
        p.error(f"--ugvs must be 1 to {most} (the UGVs of the {SCENE} scene)")
    if args.seconds <= 0:
        p.error("--seconds must be > 0")
    result = figures(args.seconds, args.ugvs, measure(args.seconds, args.ugvs))
    if args.json:
        print(json.dumps(result))
    else:
        print_table(result)


if __name__ == "__main__":
    main()
