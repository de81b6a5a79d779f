"""Loop latency of the real networked system on loopback, with no injected delay.

    python -m bench.loop_latency [--seconds 20] [--scenario FILE]

Starts the server, the UGV and the camera as processes, drives to the scene's goal, and
reads every control step from the run store. It does so twice in one run: in the still
default scene (the baseline) and in a live scene whose movers keep the field replanning
(the built-in ``patrol`` scenario, or ``--scenario``), and prints the ratio of the two.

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
from typing import Any

import numpy as np

from camera_sim.scenes import SCENARIO_DIR
from tests.integration.system import System


def measure(seconds: float, scenario: Path | None) -> tuple[list[dict[str, Any]], dict[str, Any]]:
    """The samples of one run of ``seconds``, and the UGV's status at its end."""
    with tempfile.TemporaryDirectory() as tmp:
        system = System(Path(tmp), scenario=scenario)
        try:
            system.start_all()
            system.upload()
            run_id = system.set_goal()["run_id"]
            time.sleep(seconds)
            status = system.status()
            run = system.http.get(f"/api/runs/{run_id}", headers=system.auth).json()
        finally:
            system.close()
    return run["samples"], status


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seconds", type=float, default=20.0)
    p.add_argument("--scenario", type=Path, default=SCENARIO_DIR / "patrol.json")
    args = p.parse_args()
    still, _ = measure(args.seconds, None)
    samples, status = measure(args.seconds, args.scenario)
    live = status.get("live") or {}
    print(
        f"still scene: {len(still)} control steps; live scene {args.scenario.stem}: "
        f"{len(samples)} control steps, {live.get('replans', 0)} replans "
        f"(re-solve {live.get('replan_ms')}); {args.seconds:.0f} s each, 15 fps, 320 x 240\n"
    )
    print(
        "| measure | still p50 (ms) | still p99 (ms) | live p50 (ms) | live p99 (ms) "
        "| live max (ms) | p99 live / still | target p99 (ms) |"
    )
    print("|---|---:|---:|---:|---:|---:|---:|---:|")
    for name, key, target in (
        ("server processing", "processing_s", "2 (still), 1.5x still (live)"),
        ("end to end (capture to applied)", "loop_delay_s", "10 (still)"),
    ):
        a = 1e3 * np.array([s[key] for s in still if s[key] is not None])
        b = 1e3 * np.array([s[key] for s in samples if s[key] is not None])
        a50, a99 = np.percentile(a, [50, 99])
        b50, b99 = np.percentile(b, [50, 99])
        print(
            f"| {name} | {a50:.2f} | {a99:.2f} | {b50:.2f} | {b99:.2f} | {b.max():.2f} "
            f"| {b99 / a99:.2f} | {target} |"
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
