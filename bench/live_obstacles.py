"""Live obstacles from every frame: false obstacles, detection latency, update time.

    python -m bench.live_obstacles [--frames N] [--json]

Runs :class:`server.vision.live.LiveObstacles` on noisy JPEG frames of the "crossing"
workspace (its static obstacles; the background is an empty frame of the same camera)
at camera noise sigma 3 (the reference) and sigma 8, with the default persistence rule
beside the baseline of persistence 1 (no persistence rule), on the same frames:

- false obstacles: on N frames with no mover (a UGV drives a loop, its disc masked, as
  the server masks it), the fraction of frames with any blocked cell and the blocked
  cells per frame (every one is false). Then the same run again with, once a second
  (every 15th frame), a dark disc (r 8 px) painted into that one frame only: a
  transient that the persistence rule is there for (a glitch, a hand or a shadow
  passing); the table says how many of them blocked their own centre, and the
  fraction of that run's frames with a false obstacle;
- detection latency: a disc (r 0.15 m) appears at a random free place; which frame
  showing it (1 = the first) is the first whose view blocks its centre, and how long
  after the first such frame that is at 15 fps, over 20 appearances;
- update time: p50 and p95 of ``update`` (wall clock) over the empty run and over the
  crossing scenario's movers (a disc walking through, a sliding door), horizon 0.5 s,
  and the CPU time's p50 on the empty run (less sensitive to other load).

A third configuration shows what the clean-up does: the bare threshold, with no
persistence, opening, minimum blob size or hold.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import time
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt

from camera_sim.camera import Camera, CameraParams
from camera_sim.scenes import Scene, builtin_scenario, scene_from_scenario
from server.vision.edges import detect_edges
from server.vision.live import LiveObstacles, LiveParams
from server.vision.obstacles import Disc, ObstacleMap, build_obstacle_map
from shared import scenario as sc

FPS = 15.0
HORIZON_S = 0.5
GLITCH_EVERY = 15  # frames between one-frame dark blobs in the empty run
Frame = npt.NDArray[np.uint8]


def _jpeg(image: Frame) -> Frame:
    ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    if not ok:
        raise RuntimeError("JPEG encoding failed")
    return np.asarray(cv2.imdecode(data, cv2.IMREAD_COLOR), np.uint8)


def _loop_pose(t: float) -> tuple[float, float, float]:
    a = 2 * math.pi * t / 12.0
    return 2.0 + 1.55 * math.cos(a), 1.5 + 1.2 * math.sin(a), a + math.pi / 2


def _ugv_disc(scene: Scene, pose: tuple[float, float, float]) -> Disc:
    row, col = scene.geometry.world_to_pixel(pose[0], pose[1])
    return Disc(row, col, 0.10 / scene.geometry.resolution_m)


def _setup(scene: Scene, sigma: float, seed: int) -> tuple[Frame, ObstacleMap]:
    still = dataclasses.replace(scene, movers=())
    background = _jpeg(Camera(still, CameraParams(noise_sigma=sigma), seed=seed + 1000).frame(None))
    return background, build_obstacle_map(detect_edges(background), scene.geometry)


def _empty_run(
    scene: Scene,
    sigma: float,
    frames: int,
    seed: int,
    configs: dict[str, LiveParams],
    glitches: bool = False,
) -> dict[str, dict[str, Any]]:
    background, static = _setup(scene, sigma, seed)
    camera = Camera(dataclasses.replace(scene, movers=()), CameraParams(noise_sigma=sigma), seed)
    lives = {name: LiveObstacles(background, static, p) for name, p in configs.items()}
    out: dict[str, dict[str, Any]] = {
        name: {"false_frames": 0, "false_cells": 0, "times": [], "cpu": [], "glitched": 0}
        for name in configs
    }
    rng = np.random.default_rng(seed + 1)
    glitch_rc: tuple[int, int] | None = None
    for k in range(frames):
        t = k / FPS
        pose = _loop_pose(t)
        image = _jpeg(camera.frame(pose, t))
        if (
            glitches and k % GLITCH_EVERY == GLITCH_EVERY // 2
        ):  # a dark disc for this one frame only
            glitch_rc = int(rng.integers(20, 220)), int(rng.integers(20, 300))
            cv2.circle(image, glitch_rc[::-1], 8, (60, 55, 120), -1)
        ugv = [_ugv_disc(scene, pose)]
        for name, live in lives.items():
            t0, c0 = time.perf_counter(), time.process_time()
            view = live.update(image, t, ugv, HORIZON_S)
            out[name]["times"].append(time.perf_counter() - t0)
            out[name]["cpu"].append(time.process_time() - c0)
            cells = int(view.blocked.sum())
            out[name]["false_frames"] += cells > 0
            out[name]["false_cells"] += cells
            if glitch_rc is not None and view.blocked[glitch_rc]:
                out[name]["glitched"] += 1
        glitch_rc = None
    return out


def _latency_run(
    scene: Scene, sigma: float, trials: int, seed: int, configs: dict[str, LiveParams]
) -> dict[str, list[int]]:
    rng = np.random.default_rng(seed)
    background, static = _setup(scene, sigma, seed)
    truth = scene.truth_mask()
    geo = scene.geometry
    out: dict[str, list[int]] = {name: [] for name in configs}
    for trial in range(trials):
        while True:  # a free place, clear of the static obstacles and the walls
            x, y = rng.uniform(0.3, 3.7), rng.uniform(0.3, 2.7)
            r, c = geo.cell_of(*geo.world_to_pixel(x, y))
            if not truth[max(r - 16, 0) : r + 17, max(c - 16, 0) : c + 17].any():
                break
        appear = 0.5  # held out of view, then jumps in
        path = [[0.0, x, 9.0], [appear, x, 9.0], [appear + 1e-3, x, y]]
        disc = sc.DiscMover.model_validate({"disc": 0.15, "path": path})
        camera = Camera(
            dataclasses.replace(scene, movers=(disc,)),
            CameraParams(noise_sigma=sigma),
            seed + trial,
        )
        lives = {name: LiveObstacles(background, static, p) for name, p in configs.items()}
        first = math.ceil(appear * FPS + 1e-6)
        for k in range(first + 40):
            t = k / FPS
            image = _jpeg(camera.frame(None, t))
            for name, live in lives.items():
                view = live.update(image, t, [], HORIZON_S)
                if k >= first and view.blocked[r, c] and len(out[name]) == trial:
                    out[name].append(k - first + 1)
        for name in configs:
            if len(out[name]) == trial:
                out[name].append(-1)  # never detected
    return out


def _mover_times(
    sigma: float, frames: int, seed: int, configs: dict[str, LiveParams]
) -> dict[str, list[float]]:
    scene = scene_from_scenario(builtin_scenario("crossing"))
    background, static = _setup(scene, sigma, seed)
    camera = Camera(scene, CameraParams(noise_sigma=sigma), seed)
    lives = {name: LiveObstacles(background, static, p) for name, p in configs.items()}
    out: dict[str, list[float]] = {name: [] for name in configs}
    for k in range(frames):
        t = k / FPS
        pose = (0.3 + 0.02 * t, 0.3, 0.0)
        image = _jpeg(camera.frame(pose, t))
        ugv = [_ugv_disc(scene, pose)]
        for name, live in lives.items():
            t0 = time.perf_counter()
            live.update(image, t, ugv, HORIZON_S)
            out[name].append(time.perf_counter() - t0)
    return out


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawTextHelpFormatter)
    p.add_argument("--frames", type=int, default=300, help="frames per empty run (300)")
    p.add_argument("--trials", type=int, default=20, help="appearances per latency run (20)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--sigmas", default="3,8", help="camera noise levels (3,8)")
    p.add_argument("--json", action="store_true", help="print the figures as JSON")
    args = p.parse_args()
    default = LiveParams()
    configs = {
        f"persistence {default.persistence} (ours)": default,
        "persistence 1 (baseline)": LiveParams(persistence=1),
        "raw threshold (no persistence, opening, blob size, hold)": LiveParams(
            persistence=1, opening_px=0, min_blob_px=1, hold_threshold=default.diff_threshold
        ),
    }
    scene = dataclasses.replace(scene_from_scenario(builtin_scenario("crossing")), movers=())
    rows: list[dict[str, Any]] = []
    for sigma in (float(v) for v in args.sigmas.split(",")):
        empty = _empty_run(scene, sigma, args.frames, args.seed, configs)
        glitched = _empty_run(scene, sigma, args.frames, args.seed, configs, glitches=True)
        latency = _latency_run(scene, sigma, args.trials, args.seed, configs)
        movers = _mover_times(sigma, min(args.frames, 150), args.seed, configs)
        for name in configs:
            lat = np.array(latency[name], float)
            seen = lat[lat > 0]
            times = np.array(empty[name]["times"] + movers[name]) * 1e3
            cpu = np.array(empty[name]["cpu"]) * 1e3
            rows.append(
                {
                    "sigma": sigma,
                    "config": name,
                    "frames": args.frames,
                    "false_frame_fraction": empty[name]["false_frames"] / args.frames,
                    "false_cells_per_frame": empty[name]["false_cells"] / args.frames,
                    "glitches": args.frames // GLITCH_EVERY,
                    "glitches_blocked": glitched[name]["glitched"],
                    "glitch_run_false_frame_fraction": glitched[name]["false_frames"] / args.frames,
                    "missed": int((lat < 0).sum()),
                    "latency_frames_mean": float(seen.mean()) if seen.size else None,
                    "latency_frames_max": int(seen.max()) if seen.size else None,
                    "latency_ms_mean": float((seen.mean() - 1) * 1e3 / FPS) if seen.size else None,
                    "update_ms_p50": float(np.percentile(times, 50)),
                    "update_ms_p95": float(np.percentile(times, 95)),
                    "update_cpu_ms_p50": float(np.percentile(cpu, 50)),
                    "update_ms_p50_movers": float(np.percentile(np.array(movers[name]) * 1e3, 50)),
                    "update_ms_p95_movers": float(np.percentile(np.array(movers[name]) * 1e3, 95)),
                }
            )
    if args.json:
        print(json.dumps(rows, indent=2))
        return
    print(
        f"crossing workspace, {args.frames} empty frames and {args.trials} appearances per "
        f"noise level, JPEG q85, horizon {HORIZON_S} s\n"
    )
    print(
        "| noise sigma | config | frames with a false obstacle | false cells per frame | "
        "one-frame blobs blocked (frames with a false obstacle) | "
        "blocked in frame n showing it, mean (max) | ms after the first such frame | "
        "update p50 / p95 ms | "
        "with movers p50 / p95 ms | CPU p50 ms (empty) |"
    )
    print("|---:|---|---:|---:|---:|---:|---:|---:|---:|---:|")
    for r in rows:
        lat = (
            f"{r['latency_frames_mean']:.2f} ({r['latency_frames_max']})"
            if r["latency_frames_mean"] is not None
            else "never"
        )
        missed = f", {r['missed']} missed" if r["missed"] else ""
        ms = f"{r['latency_ms_mean']:.0f}" if r["latency_ms_mean"] is not None else "-"
        print(
            f"| {r['sigma']:.0f} | {r['config']} | {100 * r['false_frame_fraction']:.1f} % | "
            f"{r['false_cells_per_frame']:.2f} | {r['glitches_blocked']} of {r['glitches']} "
            f"({100 * r['glitch_run_false_frame_fraction']:.1f} %) | "
            f"{lat}{missed} | {ms} | "
            f"{r['update_ms_p50']:.2f} / {r['update_ms_p95']:.2f} | "
            f"{r['update_ms_p50_movers']:.2f} / {r['update_ms_p95_movers']:.2f} | "
            f"{r['update_cpu_ms_p50']:.2f} |"
        )


if __name__ == "__main__":
    main()
