"""Localization error against the true pose, over noisy JPEG frames.

    python -m bench.localize [--frames 300] [--scene NAME]

Our localizer (soft-weighted colour centroids) beside a baseline measured in the same
run: the same blob, but hard-thresholded centroids. Target: position RMS <= 0.5 px and
heading RMS <= 2 degrees.
"""

from __future__ import annotations

import argparse
import math
import statistics
import time

import numpy as np

from camera_sim.camera import Camera
from camera_sim.scenes import DEFAULT_SCENE, scene_by_name
from server.vision.localize import LocalizerParams, localize
from shared.images import decode_image


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--frames", type=int, default=300)
    p.add_argument("--scene", default=DEFAULT_SCENE)
    p.add_argument("--seed", type=int, default=0)
    args = p.parse_args()
    scene = scene_by_name(args.scene)
    camera = Camera(scene, seed=args.seed)
    truth_mask = scene.truth_mask()
    rng = np.random.default_rng(args.seed)
    # A hard threshold: the ramp collapsed to a step at its midpoint.
    hard = LocalizerParams(score_low=44.9, score_high=45.0)
    results: dict[str, list[tuple[float, float]]] = {"ours (soft)": [], "hard threshold": []}
    times: dict[str, list[float]] = {k: [] for k in results}
    res = scene.geometry.resolution_m
    for _ in range(args.frames):
        while True:
            x, y = rng.uniform(0.15, 3.85), rng.uniform(0.15, 2.85)
            row, col = scene.geometry.cell_of(*scene.geometry.world_to_pixel(x, y))
            if not truth_mask[row, col]:
                break
        theta = rng.uniform(-math.pi, math.pi)
        frame = decode_image(camera.jpeg((x, y, theta)))
        for name, params in (("ours (soft)", None), ("hard threshold", hard)):
            t0 = time.perf_counter()
            est = localize(frame, scene.geometry, params)
            times[name].append(time.perf_counter() - t0)
            dtheta = (est.theta - theta + math.pi) % (2 * math.pi) - math.pi
            results[name].append((math.hypot(est.x - x, est.y - y) / res, math.degrees(dtheta)))
    print(f"{args.frames} JPEG frames of '{scene.name}', noise sigma 3, quality 85\n")
    print(
        "| localizer | position RMS (px) | position max (px) | heading RMS (deg) | "
        "heading max (deg) | ms per frame |"
    )
    print("|---|---:|---:|---:|---:|---:|")
    for name, errs in results.items():
        pos = np.array([e[0] for e in errs])
        head = np.array([e[1] for e in errs])
        print(
            f"| {name} | {np.sqrt(np.mean(pos**2)):.3f} | {pos.max():.3f} | "
            f"{np.sqrt(np.mean(head**2)):.2f} | {np.abs(head).max():.2f} | "
            f"{1e3 * statistics.median(times[name]):.2f} |"
        )


if __name__ == "__main__":
    main()
