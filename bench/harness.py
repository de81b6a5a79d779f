"""How much faster than real time the virtual-time harness runs the full loop.

    python -m bench.harness [--scene NAME] [--delay 0.3] [--repeat 3]

Every frame is rendered, JPEG-encoded, decoded and localized, as in the networked
system. The baseline is real time itself (a 30 s run takes 30 s on the real system);
the target is at least 50x for a 30 s run. Also times each stage of one frame.
"""

from __future__ import annotations

import argparse
import statistics
import time

from camera_sim.camera import Camera
from camera_sim.scenes import DEFAULT_SCENE, scene_by_name
from experiments.harness import run
from experiments.run_types import RunConfig
from server.vision.localize import localize
from shared.images import decode_image


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--scene", default=DEFAULT_SCENE)
    p.add_argument("--delay", type=float, default=0.3)
    p.add_argument("--repeat", type=int, default=3)
    p.add_argument("--sim-seconds", type=float, default=30.0)
    args = p.parse_args()
    scene = scene_by_name(args.scene)
    cfg = RunConfig(scene, delay_s=args.delay, max_time_s=args.sim_seconds)
    run(RunConfig(scene, max_time_s=1.0))  # warm numba and SuperLU
    walls, sims = [], []
    for _ in range(args.repeat):
        result = run(cfg)
        walls.append(result.wall_s)
        sims.append(result.time_s)
    wall = statistics.median(walls)
    sim = statistics.median(sims)
    print(f"scene {scene.name}, delay {args.delay} s, {args.repeat} runs")
    print("| runtime | simulated s | wall s | speed vs real time |")
    print("|---|---:|---:|---:|")
    print(f"| real system (baseline) | {sim:.1f} | {sim:.1f} | 1x |")
    print(f"| virtual-time harness | {sim:.1f} | {wall:.2f} | {sim / wall:.0f}x |")

    camera = Camera(scene, seed=0)
    pose = scene.start
    stages = {"render + JPEG encode": 0.0, "JPEG decode": 0.0, "localize": 0.0}
    n = 300
    for _ in range(n):
        t0 = time.perf_counter()
        data = camera.jpeg(pose)
        t1 = time.perf_counter()
        frame = decode_image(data)
        t2 = time.perf_counter()
        localize(frame, scene.geometry)
        t3 = time.perf_counter()
        stages["render + JPEG encode"] += t1 - t0
        stages["JPEG decode"] += t2 - t1
        stages["localize"] += t3 - t2
    print("\n| stage of one frame | ms |")
    print("|---|---:|")
    for name, total in stages.items():
        print(f"| {name} | {1e3 * total / n:.3f} |")


if __name__ == "__main__":
    main()
