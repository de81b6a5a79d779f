"""Localization error against the true pose, over noisy JPEG frames: the disc marking
against the fleet's ArUco markers, at 320 x 240 and 640 x 480; and what 640 x 480 costs
the planner.

    python -m bench.localize [--frames 300] [--scene NAME] [--seed 0] [--repeat 3] [--json]

The same seeded poses at both resolutions (centres on the floor, clear of obstacles,
at least 0.3 m apart), the same camera (noise sigma 3, lens blur 0.6 px, JPEG quality
85). Each frame is rendered, JPEG-coded and decoded, then timed through:

- ``disc, soft``: today's localizer (``server/vision/localize.py``) on the disc marking,
  one UGV a frame, the whole frame searched (no hint);
- ``disc, hard``: its baseline, the same blob with hard-thresholded centroids;
- ``marker``: ``localize_markers`` (``server/vision/markers.py``) on one marked UGV;
- ``marker x4``: the same on four marked UGVs a frame (cost per frame and per UGV).

A UGV is detected when the localizer returns its pose (the marker localizer: its id);
"false ids" counts ids returned that are in no UGV's frame. Errors are over the
detected ones. Target: position RMS <= 0.5 px, heading RMS <= 2 degrees.

Then the planner on the scene's obstacle map at each resolution (edges and obstacles
from the camera's empty frame, as when a workspace is uploaded), the median of
``--repeat`` runs after one untimed warm-up: ``HarmonicPlanner(free, geometry)``, a
``plan(start, goal)``, ``prepare_live()`` and two ``replan``s (the first of a run, and
the next frame's) on the map with a disc mover (radius 0.18 m, 0.5 m/s) stamped
halfway between start and goal as bench/replan.py stamps movers.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from functools import partial
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from bench.replan import mover_stamp
from camera_sim.camera import Camera
from camera_sim.scenes import DEFAULT_SCENE, Round, Scene, builtin_scenario, scene_from_scenario
from server.planning.hpf import HarmonicPlanner
from server.planning.live import compile_kernels
from server.vision.edges import detect_edges
from server.vision.localize import LocalizerParams, PoseEstimate, UGVNotFound, localize
from server.vision.markers import localize_markers
from server.vision.obstacles import build_obstacle_map
from shared.images import decode_image
from shared.markers import MAX_UGV_MARKER

Pose = tuple[float, float, float]
T = TypeVar("T")
RESOLUTIONS = ((320, 240), (640, 480))
UGVS_PER_FRAME = 4
GAP_M = 0.3  # between two UGVs' centres
# A hard threshold: the ramp collapsed to a step at its midpoint.
HARD = LocalizerParams(score_low=44.9, score_high=45.0)


@dataclass
class Tally:
    """One localizer's results at one resolution."""

    ugvs: int = 0
    detected: int = 0
    false_ids: int = 0
    pos_px: list[float] = field(default_factory=list)
    head_deg: list[float] = field(default_factory=list)
    ms: list[float] = field(default_factory=list)  # per frame

    def add(self, truth: dict[int, Pose], found: dict[int, PoseEstimate], res_m: float) -> None:
        self.ugvs += len(truth)
        self.false_ids += len(set(found) - set(truth))
        for key, (x, y, theta) in truth.items():
            est = found.get(key)
            if est is None:
                continue
            self.detected += 1
            self.pos_px.append(math.hypot(est.x - x, est.y - y) / res_m)
            dtheta = (est.theta - theta + math.pi) % (2 * math.pi) - math.pi
            self.head_deg.append(math.degrees(dtheta))

    def summary(self, res_m: float, per_frame: int) -> dict[str, float | int | None]:
        pos, head = np.array(self.pos_px), np.array(self.head_deg)
        ms = np.array(self.ms)
        rms_px = float(np.sqrt(np.mean(pos**2))) if pos.size else None
        return {
            "ugvs": self.ugvs,
            "detected": self.detected,
            "detection_rate": self.detected / self.ugvs if self.ugvs else None,
            "false_ids": self.false_ids,
            "position_rms_px": rms_px,
            "position_rms_cm": None if rms_px is None else 100 * rms_px * res_m,
            "position_max_px": float(pos.max()) if pos.size else None,
            "heading_rms_deg": float(np.sqrt(np.mean(head**2))) if head.size else None,
            "heading_max_deg": float(np.abs(head).max()) if head.size else None,
            "median_ms": float(np.median(ms)),
            "p95_ms": float(np.percentile(ms, 95)),
            "median_ms_per_ugv": float(np.median(ms)) / per_frame,
        }


def scene_at(name: str, pixels: tuple[int, int]) -> Scene:
    return scene_from_scenario(builtin_scenario(name).model_copy(update={"pixels": pixels}))


def seeded_frames(scene: Scene, frames: int, seed: int) -> list[tuple[list[Pose], list[int]]]:
    """Per frame, UGVS_PER_FRAME poses (centres on the floor, GAP_M apart) and as many
    distinct marker ids; the one-UGV frames use the first of each."""
    geo = scene.geometry
    mask = scene.truth_mask()
    rng = np.random.default_rng(seed)
    out = []
    for _ in range(frames):
        poses: list[Pose] = []
        while len(poses) < UGVS_PER_FRAME:
            x, y = rng.uniform(0.15, 3.85), rng.uniform(0.15, 2.85)
            if mask[geo.cell_of(*geo.world_to_pixel(x, y))]:
                continue
            if all(math.hypot(x - p[0], y - p[1]) >= GAP_M for p in poses):
                poses.append((x, y, rng.uniform(-math.pi, math.pi)))
        ids = rng.choice(MAX_UGV_MARKER + 1, size=UGVS_PER_FRAME, replace=False)
        out.append((poses, [int(i) for i in ids]))
    return out


def timed(fn: Callable[[], T]) -> tuple[float, T]:
    t0 = time.perf_counter()
    out = fn()
    return 1e3 * (time.perf_counter() - t0), out


def disc_found(
    image: npt.NDArray[np.uint8], scene: Scene, params: LocalizerParams | None
) -> dict[int, PoseEstimate]:
    try:
        return {0: localize(image, scene.geometry, params)}
    except UGVNotFound:
        return {}


def measure_localizers(
    scene_name: str, pixels: tuple[int, int], frames: list[tuple[list[Pose], list[int]]], seed: int
) -> dict[str, dict[str, float | int | None]]:
    scene = scene_at(scene_name, pixels)
    geo = scene.geometry
    camera = Camera(scene, seed=seed)
    tallies = {name: Tally() for name in ("disc, soft", "disc, hard", "marker", "marker x4")}
    for poses, ids in frames:
        disc = decode_image(camera.jpeg(poses[0]))
        for name, params in (("disc, soft", None), ("disc, hard", HARD)):
            ms, found = timed(partial(disc_found, disc, scene, params))
            tallies[name].ms.append(ms)
            tallies[name].add({0: poses[0]}, found, geo.resolution_m)
        one = decode_image(camera.jpeg_ugvs([(poses[0], ids[0])]))
        ms, found = timed(partial(localize_markers, one, geo))
        tallies["marker"].ms.append(ms)
        tallies["marker"].add({ids[0]: poses[0]}, found, geo.resolution_m)
        four = decode_image(camera.jpeg_ugvs(list(zip(poses, ids, strict=True))))
        ms, found = timed(partial(localize_markers, four, geo))
        tallies["marker x4"].ms.append(ms)
        truth = dict(zip(ids, poses, strict=True))
        tallies["marker x4"].add(truth, found, geo.resolution_m)
    return {
        name: t.summary(geo.resolution_m, UGVS_PER_FRAME if name == "marker x4" else 1)
        for name, t in tallies.items()
    }


def measure_planner(
    scene_name: str, pixels: tuple[int, int], repeat: int, seed: int
) -> dict[str, float | int | str]:
    scene = scene_at(scene_name, pixels)
    geo = scene.geometry
    image = Camera(scene, seed=seed).empty_frame()
    free = build_obstacle_map(detect_edges(image), geo).free
    start, goal = scene.start_xy, scene.goal_xy
    mid = ((start[0] + goal[0]) / 2, (start[1] + goal[1]) / 2)
    velocity = (0.5, 0.0)
    live = [
        free & ~mover_stamp(geo, Round(mid[0] + velocity[0] * t, mid[1], 0.18), velocity)
        for t in (0.0, 1 / 15)
    ]
    steps: dict[str, list[float]] = {
        "HarmonicPlanner(free, geometry)": [],
        "plan(start, goal)": [],
        "prepare_live()": [],
        "replan, first of a run": [],
        "replan, next frame": [],
    }
    names = list(steps)
    method = ""
    for k in range(repeat + 1):  # the first is a warm-up
        ms = [0.0] * 5
        ms[0], planner = timed(lambda: HarmonicPlanner(free, geo))
        ms[1], _ = timed(partial(planner.plan, start, goal))
        ms[2], _ = timed(planner.prepare_live)
        ms[3], _ = timed(partial(planner.replan, live[0], start, goal))
        ms[4], _ = timed(partial(planner.replan, live[1], start, goal))
        method = planner.replan_method or ""
        if k:
            for name, value in zip(names, ms, strict=True):
                steps[name].append(value)
    out: dict[str, float | int | str] = {n: statistics.median(v) for n, v in steps.items()}
    out["free_cells"] = int(free.sum())
    out["replan_method"] = method
    return out


def _f(value: object, fmt: str) -> str:
    return "-" if value is None else format(value, fmt)


def print_tables(out: dict[str, object]) -> None:
    loc = out["localizers"]
    plan = out["planner"]
    assert isinstance(loc, dict) and isinstance(plan, dict)
    print(
        f"{out['frames']} frames of '{out['scene']}' at each resolution, noise sigma 3, "
        f"blur 0.6 px, JPEG quality 85; marker x4: {UGVS_PER_FRAME} UGVs a frame\n"
    )
    print(
        "| resolution | localizer | detected | false ids | position RMS (px) | "
        "position RMS (cm) | position max (px) | heading RMS (deg) | heading max (deg) | "
        "median ms/frame | p95 ms/frame | median ms/UGV |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---:|---:|---:|---:|---:|")
    for res, rows in loc.items():
        for name, s in rows.items():
            print(
                f"| {res} | {name} | {s['detected']}/{s['ugvs']} "
                f"({100 * s['detection_rate']:.1f} %) | {s['false_ids']} | "
                f"{_f(s['position_rms_px'], '.3f')} | {_f(s['position_rms_cm'], '.3f')} | "
                f"{_f(s['position_max_px'], '.3f')} | {_f(s['heading_rms_deg'], '.2f')} | "
                f"{_f(s['heading_max_deg'], '.2f')} | {s['median_ms']:.2f} | "
                f"{s['p95_ms']:.2f} | {s['median_ms_per_ugv']:.2f} |"
            )
    print("\nratios measured in this run (marker / disc, soft):\n")
    print("| marker at | disc at | position RMS (cm) | heading RMS | median ms/frame |")
    print("|---|---|---:|---:|---:|")
    for marker_res, disc_res in out["pairs"]:  # type: ignore[attr-defined]
        m, d = loc[marker_res]["marker"], loc[disc_res]["disc, soft"]
        cells = []
        for key in ("position_rms_cm", "heading_rms_deg", "median_ms"):
            cells.append("-" if m[key] is None or not d[key] else f"{m[key] / d[key]:.2f}x")
        print(f"| {marker_res} | {disc_res} | " + " | ".join(cells) + " |")
    print(f"\nthe planner on '{out['scene']}' (median of {out['repeat']} after a warm-up):\n")
    (lo, a), (hi, b) = plan.items()
    print(f"| step | {lo} (ms) | {hi} (ms) | {hi} / {lo} |")
    print("|---|---:|---:|---:|")
    for step, value in a.items():
        if isinstance(value, float):
            print(f"| {step} | {value:.2f} | {b[step]:.2f} | {b[step] / value:.2f}x |")
    print(
        f"| free cells | {a['free_cells']} | {b['free_cells']} | "
        f"{b['free_cells'] / a['free_cells']:.2f}x |"
    )
    print(f"\nlive re-solve: {a['replan_method']} at {lo}, {b['replan_method']} at {hi}")


def main(argv: Sequence[str] | None = None) -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--frames", type=int, default=300, help="frames per resolution")
    p.add_argument("--scene", default=DEFAULT_SCENE)
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--repeat", type=int, default=3, help="planner runs per resolution")
    p.add_argument("--json", action="store_true")
    args = p.parse_args(argv)
    compile_kernels()
    frames = seeded_frames(scene_at(args.scene, RESOLUTIONS[0]), args.frames, args.seed)
    names = [f"{w}x{h}" for w, h in RESOLUTIONS]
    out: dict[str, object] = {
        "scene": args.scene,
        "frames": args.frames,
        "seed": args.seed,
        "repeat": args.repeat,
        "localizers": {
            name: measure_localizers(args.scene, px, frames, args.seed)
            for name, px in zip(names, RESOLUTIONS, strict=True)
        },
        "pairs": [(names[0], names[0]), (names[1], names[1]), (names[1], names[0])],
        "planner": {
            name: measure_planner(args.scene, px, args.repeat, args.seed)
            for name, px in zip(names, RESOLUTIONS, strict=True)
        },
    }
    if args.json:
        print(json.dumps(out))
    else:
        print_tables(out)


if __name__ == "__main__":
    main()
