"""Every still built-in scene at several loop delays: the paper's metrics.

python -m bench.scenes [--delays 0.1,0.3,1.2] [--gsm off|gsm|gsm+predict|predict]
                       [--jitter-fraction 0.1] [--seed 0]
"""

from __future__ import annotations

import argparse

from camera_sim.scenes import STILL_SCENES, scene_by_name
from experiments.harness import run
from experiments.run_types import RunConfig
from experiments.runner import GSM_VARIANTS
from server.control.gsm import GsmOptions


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--delays", default="0.1,0.3,1.2")
    p.add_argument("--gsm", choices=["off", *GSM_VARIANTS], default="off")
    p.add_argument("--jitter-fraction", type=float, default=0.0)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    delays = [float(d) for d in args.delays.split(",")]
    gsm = None if args.gsm == "off" else GsmOptions.from_variant(GSM_VARIANTS[args.gsm])
    print(f"GSM: {args.gsm}; jitter {100 * args.jitter_fraction:.0f} % of the delay\n")
    print(
        "| scene | delay (s) | outcome | time (s) | mean error (cm) | median (cm) | max (cm) "
        "| min clearance (cm) |"
    )
    print("|---|---:|---|---:|---:|---:|---:|---:|")
    for name in STILL_SCENES:
        for delay in delays:
            config = RunConfig(
                scene_by_name(name),
                delay_s=delay,
                jitter_s=args.jitter_fraction * delay,
                gsm=gsm,
                seed=args.seed,
                max_time_s=300.0,
            )
            s = run(config).summary()
            e = s["distance_error_cm"]
            print(
                f"| {name} | {delay} | {s['final_state']} | {s['time_s']:.1f} | {e['mean']:.2f} "
                f"| {e['median']:.2f} | {e['max']:.2f} | {s['min_clearance_cm']:.1f} |"
            )


if __name__ == "__main__":
    main()
