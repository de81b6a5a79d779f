"""Re-solving the harmonic field at frame rate on maps that change as in moving scenes.

    python -m bench.replan [--frames N] [--every K] [--alternatives] [--json]

Each scenario is a built-in scene's static map (the truth mask grown by the robot
radius 0.10 m plus the margin 0.03 m) with movers stamped on it frame by frame at
15 fps, each grown by the same 0.13 m and smeared 0.6 s ahead along its motion:

- ``disc-0.25`` / ``disc-0.5`` / ``disc-1.0``: a disc mover of radius 0.18 m crossing
  the several-boxes room at that speed (m/s);
- ``door``: the corridor scene, where a 0.6 x 0.1 m door slides into the gap of the
  first wall in 1.5 s, stays shut 10 s (the goal is then cut off from the start) and
  opens in 1.5 s; of the shut frames, whose maps are all the same, only the first and
  last 8 are solved;
- ``oncoming``: a disc coming the other way down a straight corridor 1.2 m wide;
- ``crossing``: the crossing scene's own movers (a disc and a sliding door).

Per frame it times ours, what the server runs (``LiveField``: the map pooled to a
2.5 cm grid, warm multigrid to ``LIVE_TOLERANCE``), and, on every K-th frame, the
baselines on the same map: ``scipy.sparse.linalg.spsolve`` on ``dirichlet_system``
and a cold ``LaplaceMap(free).field(goal)`` (factorize, then solve) at the camera's
320 x 240, and the cold factorization on the pooled 2.5 cm map (``cold-2.5cm``: what
the coarser grid alone buys). Guidance success
is judged as bench/hpf.py judges it, on a uniform sample of start cells connected to
the goal, plus the field's local maxima (any but the goal is a failure).
``--alternatives`` also times the candidates that were not chosen (bench/live_variants.py),
each over all frames. The exit status is 1 if any of our fields fails guidance.
"""

from __future__ import annotations

import argparse
import json
import math
import statistics
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from functools import partial
from typing import TypeVar

import numpy as np
import numpy.typing as npt

from bench.hpf import spsolve_field
from bench.live_variants import AGGREGATION, GCR, STATIC_SCALE, SolverOptions
from bench.maps import BenchMap
from camera_sim.scenes import REFERENCE_GEOMETRY, Box, Round, Scene, draw_shapes, scene_by_name
from server.planning.hpf import HarmonicField, LaplaceMap
from server.planning.live import (
    LiveField,
    LiveFieldSolver,
    field_factor,
    has_false_maximum,
    pool_free,
)
from server.vision.obstacles import grow
from shared.errors import GoalOccupied
from shared.geometry import GridGeometry

BoolGrid = npt.NDArray[np.bool_]
T = TypeVar("T")
FPS = 15.0
GROW_M = 0.10 + 0.03  # robot radius + margin, as server/vision/obstacles.py grows
LOOKAHEAD_S = 0.6  # movers are smeared this far ahead along their motion
STARTS = 2000  # sampled start cells per field


@dataclass(frozen=True)
class Frame:
    free: BoolGrid
    goal: tuple[int, int]


@dataclass
class Scenario:
    name: str
    static: BoolGrid
    frames: list[Frame]


@dataclass
class Timings:
    ms: list[float] = field(default_factory=list)
    reached: int = 0
    starts: int = 0
    maxima: int = 0  # fields with a local maximum other than the goal
    methods: dict[str, int] = field(default_factory=dict)

    def add_success(self, reached: int, starts: int, maximum: bool) -> None:
        self.reached += reached
        self.starts += starts
        self.maxima += int(maximum)

    @property
    def success(self) -> float | None:
        if not self.starts:
            return None
        return self.reached / self.starts if not self.maxima else 0.0

    def summary(self) -> dict[str, object]:
        ms = sorted(self.ms)
        return {
            "frames": len(ms),
            "p50_ms": _percentile(ms, 50),
            "p95_ms": _percentile(ms, 95),
            "max_ms": ms[-1] if ms else None,
            "success": self.success,
            "fields_with_false_maxima": self.maxima,
            "methods": dict(self.methods),
        }


def _percentile(sorted_ms: list[float], q: float) -> float | None:
    if not sorted_ms:
        return None
    return float(np.percentile(np.asarray(sorted_ms), q))


# ----------------------------------------------------------------------------- maps


def grown_free(obstacles: BoolGrid, geometry: GridGeometry) -> BoolGrid:
    return grow(obstacles, GROW_M / geometry.resolution_m, True)


def mover_stamp(
    geometry: GridGeometry, shape: Box | Round, velocity: tuple[float, float]
) -> BoolGrid:
    """Cells a mover blocks: its shape swept 0.6 s ahead, grown by robot radius + margin."""
    canvas = np.zeros((geometry.height, geometry.width), np.uint8)
    vx, vy = velocity
    steps = max(1, math.ceil(math.hypot(vx, vy) * LOOKAHEAD_S / (0.5 * geometry.resolution_m)))
    for k in range(steps + 1):
        t = LOOKAHEAD_S * k / steps
        if isinstance(shape, Round):
            moved: Box | Round = Round(shape.x + vx * t, shape.y + vy * t, shape.r)
        else:
            moved = Box(shape.x + vx * t, shape.y + vy * t, shape.w, shape.h)
        draw_shapes(canvas, (moved,), geometry, 1, 1)
    return ~grow(canvas > 0, GROW_M / geometry.resolution_m, False)


def moving_scenario(
    name: str,
    scene: Scene,
    shapes_at: Callable[[float], list[tuple[Box | Round, tuple[float, float]]]],
    times: list[float],
) -> Scenario:
    geo = scene.geometry
    static = grown_free(scene.truth_mask(), geo)
    goal = geo.cell_of(*geo.world_to_pixel(*scene.goal_xy))
    frames = []
    for t in times:
        live = static.copy()
        for shape, velocity in shapes_at(t):
            live &= ~mover_stamp(geo, shape, velocity)
        frames.append(Frame(live, goal))
    return Scenario(name, static, frames)


def frame_times(duration_s: float, limit: int) -> list[float]:
    n = min(limit, int(duration_s * FPS) + 1)
    return [k / FPS for k in range(n)]


def disc_crossing(speed: float, limit: int) -> Scenario:
    scene = scene_by_name("several-boxes")
    x0, x1, y = 0.2, 3.8, 1.55

    def at(t: float) -> list[tuple[Box | Round, tuple[float, float]]]:
        return [(Round(x0 + speed * t, y, 0.18), (speed, 0.0))]

    return moving_scenario(f"disc-{speed:g}", scene, at, frame_times((x1 - x0) / speed, limit))


def door(limit: int) -> Scenario:
    """The corridor scene's first wall leaves a gap at y < 0.9 m; the door shuts it."""
    scene = scene_by_name("corridor")
    open_y, shut_y, move_s, shut_s = -0.35, 0.45, 1.5, 10.0
    speed = (shut_y - open_y) / move_s

    def at(t: float) -> list[tuple[Box | Round, tuple[float, float]]]:
        if t < move_s:
            y, v = open_y + speed * t, speed
        elif t < move_s + shut_s:
            y, v = shut_y, 0.0
        elif t < 2 * move_s + shut_s:
            y, v = shut_y - speed * (t - move_s - shut_s), -speed
        else:
            y, v = open_y, 0.0
        return [(Box(1.0, y, 0.1, 0.6), (0.0, v))]

    ticks = [k / FPS for k in range(int((2 * move_s + shut_s) * FPS) + 8)]
    keep = [t for t in ticks if t < move_s + 8 / FPS or t >= move_s + shut_s - 8 / FPS]
    half = max(1, limit // 2)
    closing = [t for t in keep if t < move_s + shut_s / 2][:half]
    opening = [t for t in keep if t >= move_s + shut_s / 2][:half]
    return moving_scenario("door", scene, at, closing + opening)


def oncoming(limit: int) -> Scenario:
    """A straight corridor 1.2 m wide along x, the goal at its far end; a disc comes
    down it toward the UGV, a little off its centre line."""
    walls = (Box(2.0, 0.85, 3.2, 0.1), Box(2.0, 2.15, 3.2, 0.1))
    scene = Scene("corridor-1.2", REFERENCE_GEOMETRY, walls, (0.6, 1.5, 0.0), (3.4, 1.5))
    speed, x0 = 0.5, 2.9

    def at(t: float) -> list[tuple[Box | Round, tuple[float, float]]]:
        return [(Round(x0 - speed * t, 1.62, 0.18), (-speed, 0.0))]

    return moving_scenario("oncoming", scene, at, frame_times(2.4 / speed, limit))


def crossing(limit: int) -> Scenario:
    scene = scene_by_name("crossing")
    dt = 1.0 / FPS

    def at(t: float) -> list[tuple[Box | Round, tuple[float, float]]]:
        out: list[tuple[Box | Round, tuple[float, float]]] = []
        for now, ahead in zip(scene.movers_at(t), scene.movers_at(t + dt), strict=True):
            out.append((now, ((ahead.x - now.x) / dt, (ahead.y - now.y) / dt)))
        return out

    return moving_scenario("crossing", scene, at, frame_times(8.0, limit))


def scenarios(limit: int) -> Iterator[Scenario]:
    for speed in (0.25, 0.5, 1.0):
        yield disc_crossing(speed, limit)
    yield door(limit)
    yield oncoming(limit)
    yield crossing(limit)


# ----------------------------------------------------------------------------- judging


def guidance(field: HarmonicField, rng: np.random.Generator) -> tuple[int, int, bool]:
    """(reached, starts, false maximum) for a uniform sample of the connected cells."""
    starts = np.argwhere(field.reachable)
    if len(starts) > STARTS:
        starts = starts[np.sort(rng.choice(len(starts), STARTS, replace=False))]
    outcomes = field.outcomes(starts)
    maximum = has_false_maximum(field.log_u, field.goal[0], field.goal[1])
    return sum(o == "reached" for o in outcomes), len(outcomes), bool(maximum)


def timed(fn: Callable[[], T]) -> tuple[float, T]:
    t0 = time.perf_counter()
    out = fn()
    return 1e3 * (time.perf_counter() - t0), out


def cold_field(frame: Frame) -> HarmonicField:
    return LaplaceMap(frame.free).field(frame.goal)


def xy_of(cell: tuple[int, int]) -> tuple[float, float]:
    return REFERENCE_GEOMETRY.pixel_to_world(cell[0] + 0.0, cell[1] + 0.0)


def cold_coarse_field(frame: Frame) -> HarmonicField:
    """Today's cold factorization on the live field's coarser grid: what the grid alone
    buys."""
    k = field_factor(REFERENCE_GEOMETRY.resolution_m)
    free = pool_free(frame.free, k)
    coarse = GridGeometry(free.shape[0], free.shape[1], REFERENCE_GEOMETRY.resolution_m * k)
    goal = coarse.cell_of(*coarse.world_to_pixel(*xy_of(frame.goal)))
    free[goal] = True
    return LaplaceMap(free).field(goal)


class Method:
    """One candidate on one scenario, with the state it keeps between frames."""

    def __init__(self, name: str, static: BoolGrid) -> None:
        self.name = name
        self.live = LiveField(static, REFERENCE_GEOMETRY) if name == OURS else None
        self.solver = (
            self.live.solver
            if self.live is not None
            else LiveFieldSolver(static, **ALTERNATIVES[name])
        )

    @property
    def last_method(self) -> str:
        return self.live.last_method if self.live is not None else self.solver.last_method

    def field(self, frame: Frame) -> HarmonicField:
        if self.live is not None:
            goal = xy_of(frame.goal)
            return self.live.field(frame.free, goal, goal)
        return self.solver.field(frame.free, frame.goal)


OURS = "ours"
ALTERNATIVES: dict[str, SolverOptions] = {
    # What the server runs (server.planning.live.LiveField): warm multigrid V-cycles
    # on a 2.5 cm grid pooled from the camera's 1.25 cm one, to LIVE_TOLERANCE.
    OURS: {},
    # The same solver on the camera's own grid, to 1e-7.
    "full-grid": {},
    # The candidates not chosen (bench/live_variants.py), on the camera's grid too:
    "static-scale": STATIC_SCALE,  # scaled by the static field every frame
    "gcr": GCR,  # GCR accelerated by the V-cycle
    "aggregation": AGGREGATION,  # 2 x 2 aggregates, K-cycle
}


def run(args: argparse.Namespace) -> dict[str, object]:
    methods = list(ALTERNATIVES) if args.alternatives else [OURS]
    baselines = ("spsolve", "cold", "cold-2.5cm")
    results: dict[str, Timings] = {m: Timings() for m in [*methods, *baselines]}
    paired: dict[str, list[float]] = {"ours": [], "spsolve": [], "cold": [], "cold-2.5cm": []}
    per_scenario: dict[str, dict[str, object]] = {}
    rng = np.random.default_rng(0)
    for sc in scenarios(args.frames):
        solvers = {m: Method(m, sc.static) for m in methods}
        ours_ms: list[float] = []
        for i, frame in enumerate(sc.frames):
            try:
                LaplaceMap(frame.free).check_goal(frame.goal)
            except GoalOccupied:
                continue  # a mover stands on the goal: nothing to plan this frame
            for m, solver in solvers.items():
                ms, fld = timed(partial(solver.field, frame))
                t = results[m]
                t.ms.append(ms)
                t.methods[solver.last_method] = t.methods.get(solver.last_method, 0) + 1
                if m == OURS:
                    ours_ms.append(ms)
                if m == OURS or args.judge_alternatives:
                    t.add_success(*guidance(fld, rng))
            if i % args.every:
                continue
            bm = BenchMap(sc.name, frame.free, frame.goal)
            ms_sp, log_u = timed(partial(spsolve_field, bm))
            sp = HarmonicField(frame.free, frame.goal, log_u)
            ms_cold, cold = timed(partial(cold_field, frame))
            ms_coarse, coarse = timed(partial(cold_coarse_field, frame))
            results["spsolve"].ms.append(ms_sp)
            results["cold"].ms.append(ms_cold)
            results["cold-2.5cm"].ms.append(ms_coarse)
            results["cold-2.5cm"].add_success(*guidance(coarse, rng))
            paired["cold-2.5cm"].append(ms_coarse)
            results["spsolve"].add_success(*guidance(sp, rng))
            results["cold"].add_success(*guidance(cold, rng))
            paired["ours"].append(ours_ms[-1])
            paired["spsolve"].append(ms_sp)
            paired["cold"].append(ms_cold)
        per_scenario[sc.name] = {
            "frames": len(ours_ms),
            "p50_ms": _percentile(sorted(ours_ms), 50),
            "p95_ms": _percentile(sorted(ours_ms), 95),
            "max_ms": max(ours_ms) if ours_ms else None,
            "free_cells": int(sc.static.sum()),
        }
        if not args.json:
            s = per_scenario[sc.name]
            print(
                f"  {sc.name:10s} {s['frames']:4d} frames  ours p50 {s['p50_ms']:6.1f}"
                f"  p95 {s['p95_ms']:6.1f}  max {s['max_ms']:6.1f} ms",
                flush=True,
            )
    ratio = {
        b: statistics.median(paired[b]) / statistics.median(paired["ours"])
        for b in baselines
        if paired["ours"]
    }
    ratio_p95 = {
        b: float(np.percentile(paired[b], 95) / np.percentile(paired["ours"], 95))
        for b in baselines
        if paired["ours"]
    }
    return {
        "fps": FPS,
        "shape": [REFERENCE_GEOMETRY.height, REFERENCE_GEOMETRY.width],
        "paired_frames": len(paired["ours"]),
        "every": args.every,
        "solvers": {m: t.summary() for m, t in results.items()},
        "speedup_median_on_paired_frames": ratio,
        "speedup_p95_on_paired_frames": ratio_p95,
        "scenarios": per_scenario,
    }


def table(out: dict[str, object]) -> str:
    solvers = out["solvers"]
    assert isinstance(solvers, dict)
    rows = [
        "| solver | frames | p50 (ms) | p95 (ms) | max (ms) | guidance success | paths |",
        "|---|---:|---:|---:|---:|---:|---|",
    ]
    for name, s in solvers.items():
        succ = s["success"]
        ok = f"{100 * succ:.2f} %" if succ is not None else "-"
        paths = ", ".join(f"{k} {v}" for k, v in s["methods"].items()) or "-"
        rows.append(
            f"| {name} | {s['frames']} | {s['p50_ms']:.1f} | {s['p95_ms']:.1f} "
            f"| {s['max_ms']:.1f} | {ok} | {paths} |"
        )
    return "\n".join(rows)


def main() -> None:
    p = argparse.ArgumentParser(
        description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter
    )
    p.add_argument("--frames", type=int, default=60, help="frames per scenario at most")
    p.add_argument("--every", type=int, default=4, help="baselines on every K-th frame")
    p.add_argument("--alternatives", action="store_true", help="time the unchosen too")
    p.add_argument("--judge-alternatives", action="store_true", help="guidance checks for them too")
    p.add_argument("--json", action="store_true")
    args = p.parse_args()
    # Compile every kernel once (numba caches them), so no timing includes the JIT.
    warm = np.ones((40, 40), bool)
    for name, kw in ALTERNATIVES.items():
        if name == OURS:
            continue
        solver = LiveFieldSolver(warm, **kw)
        for k in range(3):
            live = warm.copy()
            live[10 + k : 14 + k, 10:14] = False
            solver.field(live, (30, 30)).outcomes(np.array([[1, 1]]))
    out = run(args)
    if args.json:
        print(json.dumps(out))
    else:
        print()
        print(table(out))
        print(
            f"\nours vs baselines on the same {out['paired_frames']} frames: "
            + ", ".join(
                f"{b} / ours = {r:.1f}x (median), "
                f"{out['speedup_p95_on_paired_frames'][b]:.1f}x (p95)"  # type: ignore[index]
                for b, r in out["speedup_median_on_paired_frames"].items()  # type: ignore[attr-defined]
            )
        )
    ours = out["solvers"][OURS]  # type: ignore[index]
    if ours["success"] is None or ours["success"] < 1.0:
        sys.exit(1)


if __name__ == "__main__":
    main()
