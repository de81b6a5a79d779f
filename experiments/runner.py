"""Running many simulations: picklable run specs, one function per run, any executor.

A run is described by a :class:`RunSpec` (plain data, so it pickles) and carried out by
:func:`execute`, which returns one CSV row. :func:`run_specs` hands the specs to any
``concurrent.futures.Executor``: by default a local process pool, but a user with a
cluster can pass another, such as Dask's ``Client(...).get_executor()``. There is no
scheduler here of our own.
"""

from __future__ import annotations

import csv
import math
import time
from collections.abc import Callable, Iterable, Sequence
from concurrent.futures import Executor, ProcessPoolExecutor, as_completed
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

from camera_sim.scenes import Pose, Scene, scene_by_name, scene_from_scenario
from experiments.choices import GSM_VARIANTS as GSM_VARIANTS
from experiments.harness import run
from experiments.run_types import LinkCase, RunConfig, RunResult
from server.control.gsm import GainSchedule, GsmOptions
from server.control.quadratic import Controller, ControlOutput, QuadraticParams
from server.nav_states import PlannerFactory
from server.planning.fast_marching import FastMarchingPlanner
from server.planning.hpf import HarmonicPlanner
from server.planning.interfaces import Plan
from shared.scenario import parse_scenario
from ugv_client.kinematics import UGVParams

PLANNERS: dict[str, PlannerFactory] = {"hpf": HarmonicPlanner, "fm": FastMarchingPlanner}

COLUMNS = [
    "experiment", "scene", "planner", "lookahead", "delta_l", "delay_s", "jitter_s", "gsm",
    "fixed_gain", "mean_gain", "seed",
    "start_theta_deg", "arrived", "collided", "final_state", "time_s", "path_length_m",
    "err_mean_cm", "err_median_cm", "err_max_cm", "min_clearance_cm", "cycles",
    "work_per_cycle", "control_us_per_cycle", "wall_s",
    "live", "struck", "replans", "replan_p95_ms", "blocked_s",
    "link", "lag_scale", "speed_scale", "slip_noise", "pred_err_mean_cm", "pred_err_max_cm",
]  # fmt: skip


@dataclass(frozen=True)
class RunSpec:
    experiment: str
    scene: str
    planner: str = "hpf"
    delay_s: float = 0.1
    lookahead: str = "dynamic"  # or "fixed:N"
    seed: int = 0
    start: Pose | None = None
    goal: tuple[float, float] | None = None
    max_time_s: float = 240.0
    d_max_m: float = 0.4
    jitter_s: float = 0.0
    gsm: str = "off"  # one of GSM_VARIANTS, or "fixed" / "fixed+predict" with fixed_gain
    fixed_gain: float | None = None  # with gsm="fixed...": a constant gain, not the table
    extra: dict[str, Any] = field(default_factory=dict)
    # A scenario (parsed JSON) to run instead of the built-in scene named ``scene``.
    scenario: dict[str, Any] | None = None
    live: bool = True  # obstacles from every frame; False: the empty workspace's map only
    link: LinkCase = "split"  # where the delay is: both links, or only one (harness)
    # How the UGV drives unlike the model the server predicts (ugv_client.kinematics).
    lag_scale: float = 1.0
    speed_scale: float = 1.0
    slip_noise: float = 0.0

    def make_scene(self) -> Scene:
        if self.scenario is not None:
            return scene_from_scenario(parse_scenario(self.scenario))
        return scene_by_name(self.scene)

    def gsm_config(self) -> tuple[GsmOptions | None, GainSchedule | None]:
        if self.gsm == "off":
            return None, None
        if self.gsm in ("fixed", "fixed+predict"):
            assert self.fixed_gain is not None
            options = GsmOptions(schedule=True, predict=self.gsm == "fixed+predict")
            return options, GainSchedule((0.0,), (self.fixed_gain,))
        schedule, predict = GSM_VARIANTS[self.gsm]
        return GsmOptions(schedule=schedule, predict=predict), None

    def config(self, scene: Scene) -> RunConfig:
        """The harness's configuration of this run, in ``scene``."""
        gsm, schedule = self.gsm_config()
        return RunConfig(
            scene,
            start=self.start,
            goal_xy=self.goal,
            delay_s=self.delay_s,
            jitter_s=self.jitter_s,
            gsm=gsm,
            gsm_schedule=schedule,
            controller=self.controller(),
            make_planner=PLANNERS[self.planner],
            seed=self.seed,
            max_time_s=self.max_time_s,
            live=self.live,
            link=self.link,
            ugv=self.ugv(),
        )

    def ugv(self) -> UGVParams:
        return UGVParams(
            lag_scale=self.lag_scale, speed_scale=self.speed_scale, slip_noise=self.slip_noise
        )

    def controller(self) -> QuadraticParams:
        if self.lookahead == "dynamic":
            return QuadraticParams(lookahead="dynamic", d_max_m=self.d_max_m)
        steps = int(self.lookahead.split(":", 1)[1])
        return QuadraticParams(lookahead="fixed", fixed_steps=steps, d_max_m=self.d_max_m)


class TimedController:
    """Wraps a controller to time each cycle and read the plan's work counter."""

    def __init__(self, inner: Controller) -> None:
        self.inner = inner
        self.seconds = 0.0
        self.cycles = 0
        self.work = 0

    def compute(self, pose: tuple[float, float, float], plan: Plan) -> ControlOutput:
        counter = getattr(plan, "work", None)
        before = counter[1] if counter is not None else 0
        t0 = time.perf_counter()
        out = self.inner.compute(pose, plan)
        self.seconds += time.perf_counter() - t0
        self.cycles += 1
        if counter is not None:
            self.work += counter[1] - before
        return out


def execute(spec: RunSpec) -> dict[str, Any]:
    """One simulated run, as a CSV row (a fleet's run: one row for all its UGVs)."""
    from server.control.quadratic import QuadraticCurveController

    if spec.scenario is not None and len(spec.scenario.get("ugvs", ())) > 1:
        return execute_fleet(spec)
    scene = spec.make_scene()
    timed = TimedController(QuadraticCurveController(spec.controller()))
    result = run(spec.config(scene), controller=timed)
    return row(spec, result, timed, scene.start)


def execute_fleet(spec: RunSpec) -> dict[str, Any]:
    """A run of a scenario's several UGVs at once (:mod:`experiments.harness`):
    the fleet's outcome, and each UGV's time as ``time_<id>`` and yielding as
    ``yield_<id>``."""
    from experiments.harness import run_fleet

    assert spec.scenario is not None
    scenario = parse_scenario(spec.scenario)
    result = run_fleet(scenario, spec.config(scene_from_scenario(scenario)))
    s = result.summary()
    runs = list(result.ugvs.values())
    errors = [r.distance_error_cm for r in runs]
    out: dict[str, Any] = {
        "experiment": spec.experiment,
        "scene": spec.scene,
        "planner": spec.planner,
        "lookahead": spec.lookahead,
        "delta_l": "",
        "delay_s": spec.delay_s,
        "jitter_s": spec.jitter_s,
        "gsm": spec.gsm,
        "fixed_gain": "",
        "mean_gain": round(
            sum(x.gain for r in runs for x in r.samples)
            / max(sum(len(r.samples) for r in runs), 1),
            3,
        ),
        "seed": spec.seed,
        "start_theta_deg": "",
        "arrived": s["arrived"],
        "collided": s["collided"],
        "final_state": ";".join(f"{k}:{r.final_state}" for k, r in result.ugvs.items()),
        "time_s": s["time_s"],
        "path_length_m": round(sum(r.path_length_m for r in runs), 4),
        "err_mean_cm": round(sum(e["mean"] for e in errors) / len(errors), 3),
        "err_median_cm": round(sum(e["median"] for e in errors) / len(errors), 3),
        "err_max_cm": round(max(e["max"] for e in errors), 3),
        "min_clearance_cm": round(min(r.min_clearance_cm for r in runs), 2),
        "cycles": sum(len(r.samples) for r in runs),
        "work_per_cycle": "",
        "control_us_per_cycle": "",
        "wall_s": s["wall_s"],
        "live": spec.live,
        "struck": any(r.struck for r in runs),
        "replans": sum(r.replans for r in runs),
        "replan_p95_ms": max(
            (v["replan_ms"]["p95"] for v in s["ugvs"].values() if v["replan_ms"]["p95"]),
            default="",
        ),
        "blocked_s": round(max(r.blocked_s for r in runs), 3),
        "ugv_collisions": s["ugv_collisions"],
        **mismatch_columns(spec),
    }
    for k, v in s["ugvs"].items():
        out[f"time_{k}"] = v["time_s"]
        out[f"yield_{k}"] = v["yielding_s"]
    out.update(spec.extra)
    return out


def row(
    spec: RunSpec, result: RunResult, timed: TimedController, scene_start: Pose
) -> dict[str, Any]:
    s = result.summary()
    err = s["distance_error_cm"]
    start = spec.start or scene_start
    cycles = max(timed.cycles, 1)
    out = {
        "experiment": spec.experiment,
        "scene": spec.scene,
        "planner": spec.planner,
        "lookahead": spec.lookahead,
        "delta_l": spec.lookahead.split(":", 1)[1] if spec.lookahead != "dynamic" else "",
        "delay_s": spec.delay_s,
        "jitter_s": spec.jitter_s,
        "gsm": spec.gsm,
        "fixed_gain": spec.fixed_gain if spec.fixed_gain is not None else "",
        "mean_gain": round(sum(s.gain for s in result.samples) / max(len(result.samples), 1), 3),
        "seed": spec.seed,
        "start_theta_deg": round(math.degrees(start[2]), 1),
        "arrived": s["arrived"],
        "collided": s["collided"],
        "final_state": s["final_state"],
        "time_s": s["time_s"],
        "path_length_m": s["path_length_m"],
        "err_mean_cm": err["mean"],
        "err_median_cm": err["median"],
        "err_max_cm": err["max"],
        "min_clearance_cm": s["min_clearance_cm"],
        "cycles": timed.cycles,
        "work_per_cycle": round(timed.work / cycles, 1),
        "control_us_per_cycle": round(1e6 * timed.seconds / cycles, 2),
        "wall_s": s["wall_s"],
        "live": spec.live,
        "struck": s["struck"],
        "replans": s["replans"],
        "replan_p95_ms": "" if s["replan_ms"]["p95"] is None else s["replan_ms"]["p95"],
        "blocked_s": s["blocked_s"],
        **mismatch_columns(spec),
        "pred_err_mean_cm": "" if result.prediction_cm is None else result.prediction_cm["mean"],
        "pred_err_max_cm": "" if result.prediction_cm is None else result.prediction_cm["max"],
    }
    out.update(spec.extra)
    return out


def mismatch_columns(spec: RunSpec) -> dict[str, Any]:
    """Where the delay was and how the UGV differed from its model."""
    return {
        "link": spec.link,
        "lag_scale": spec.lag_scale,
        "speed_scale": spec.speed_scale,
        "slip_noise": spec.slip_noise,
    }


def run_specs(
    specs: Sequence[RunSpec],
    executor: Executor | None = None,
    workers: int = 2,
    progress: Callable[[int, int], None] | None = None,
) -> list[dict[str, Any]]:
    """Execute every spec; rows come back in the order of ``specs``."""
    if not specs:
        return []
    own = executor is None
    pool: Executor = executor or ProcessPoolExecutor(max_workers=max(1, workers))
    try:
        futures = {pool.submit(execute, spec): i for i, spec in enumerate(specs)}
        rows: list[dict[str, Any] | None] = [None] * len(specs)
        for done, future in enumerate(as_completed(futures), start=1):
            rows[futures[future]] = future.result()
            if progress is not None:
                progress(done, len(specs))
    finally:
        if own:
            pool.shutdown()
    return [r for r in rows if r is not None]


def write_csv(path: Path, rows: Iterable[dict[str, Any]]) -> None:
    rows = list(rows)
    extra = sorted({k for r in rows for k in r} - set(COLUMNS))
    with path.open("w", newline="") as fh:
        writer = csv.DictWriter(fh, fieldnames=COLUMNS + extra)
        writer.writeheader()
        writer.writerows(rows)
