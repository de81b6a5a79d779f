"""Every built-in scene at 0.1, 0.3 and 1.2 s of loop delay: the paper's metrics.

python -m bench.scenes [--seed 0]
"""

from __future__ import annotations

import argparse

from camera_sim.scenes import SCENES
from experiments.harness import RunConfig, run


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    print(
        "| scene | delay (s) | outcome | time (s) | mean error (cm) | median (cm) | max (cm) "
        "| min clearance (cm) |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for name, make in SCENES.items():
        for delay in (0.1, 0.3, 1.2):
            s = run(RunConfig(make(), delay_s=delay, seed=args.seed)).summary()
            e = s["distance_error_cm"]
            print(
                f"| {name} | {delay} | {s['final_state']} | {s['time_s']:.1f} | {e['mean']:.2f} "
                f"| {e['median']:.2f} | {e['max']:.2f} | {s['min_clearance_cm']:.1f} |"
            )


if __name__ == "__main__":
    main()
