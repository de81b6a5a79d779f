"""Loop latency of the real networked system on loopback, with no injected delay.

    python -m bench.loop_latency [--seconds 20]

Starts the server, the UGV and the camera as processes, drives to the default goal, and
reads every control step from the run store:

* processing: the server's time from a frame received to its command sent;
* end to end: from the frame's capture (camera clock) to the command applied at the
  UGV (UGV clock; one machine, so one clock).

Targets at 320 x 240 and 15 fps: processing <= 2 ms p99, end to end <= 10 ms p99. The
baseline beside them is the frame period (66.7 ms), the budget one cycle has.
"""

from __future__ import annotations

import argparse
import tempfile
import time
from pathlib import Path

import numpy as np

from tests.integration.system import System, wait_until


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=20.0)
    args = p.parse_args()
    with tempfile.TemporaryDirectory() as tmp:
        system = System(Path(tmp))
        try:
            system.start_all()
            system.upload()
            r = system.http.post(
                "/api/ugvs/ugv1/goal", json={"x": 3.7, "y": 2.0}, headers=system.auth
            )
            r.raise_for_status()
            run_id = r.json()["run_id"]
            time.sleep(args.seconds)
            wait_until(lambda: True)
            run = system.http.get(f"/api/runs/{run_id}", headers=system.auth).json()
        finally:
            system.close()
    samples = run["samples"]
    processing = np.array([s["processing_s"] for s in samples if s["processing_s"] is not None])
    loop = np.array([s["loop_delay_s"] for s in samples if s["loop_delay_s"] is not None])
    print(f"{len(samples)} control steps over {args.seconds:.0f} s (15 fps, 320 x 240)\n")
    print("| measure | p50 (ms) | p99 (ms) | max (ms) | target p99 (ms) | frame period (ms) |")
    print("|---|---:|---:|---:|---:|---:|")
    for name, values, target in (
        ("server processing", processing, 2.0),
        ("end to end (capture to applied)", loop, 10.0),
    ):
        p50, p99 = np.percentile(values * 1e3, [50, 99])
        print(
            f"| {name} | {p50:.2f} | {p99:.2f} | {1e3 * values.max():.2f} | {target:.0f} | "
            f"{1e3 / 15:.1f} |"
        )
    # Where the worst steps fall in the run: a stall at one moment, or noise throughout.
    timed = [s for s in samples if s["loop_delay_s"] is not None]
    worst = sorted(timed, key=lambda s: s["loop_delay_s"], reverse=True)[:3]
    print("\nworst end-to-end steps:")
    for s in worst:
        print(
            f"  {s['t'] - samples[0]['t']:6.2f} s into the run (step {s['seq']}): "
            f"{1e3 * s['loop_delay_s']:.1f} ms end to end, "
            f"{1e3 * (s['processing_s'] or 0):.2f} ms processing"
        )


if __name__ == "__main__":
    main()
