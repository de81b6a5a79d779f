"""``ispace experiment delay --networked``: real processes and proxies beside virtual time.

For a few delays it runs the whole networked system (server, UGV, camera, and a netem
proxy on each link) to the default goal, scores the true trajectory from the run store
against the same ideal path, and sets it beside the virtual-time harness at the same
delay (both with the server's default: GSM with prediction). Tolerance: both arrive, and
the mean distance error and the total time agree within 1 cm or 50 %, and 25 %.
"""

from __future__ import annotations

import math
import time
from pathlib import Path
from typing import Any

import numpy as np

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from experiments.catalog import MAIN_SCENE
from experiments.harness import run
from experiments.launcher import LocalSystem, completed_run
from experiments.run_types import RunConfig
from server.control.gsm import GsmOptions
from server.maps import image_map
from server.nav_states import ACTIVE_STATES
from server.planning.hpf import HarmonicPlanner
from server.planning.path_error import distances_to_path

DELAYS = (0.1, 0.6, 1.2)
JITTER_FRACTION = 0.05


def networked_run(delay_s: float, timeout_s: float = 180.0) -> dict[str, Any]:
    scene = scene_by_name(MAIN_SCENE)
    system = LocalSystem(scene, delay_s, JITTER_FRACTION * delay_s, prefix="ispace-networked-")
    try:
        with system.client() as http:
            system.prepare(http)
            # As the virtual harness starts, with the UGV's clock sync complete (until
            # then the server holds it still, which would count against the time).
            deadline = time.monotonic() + 30
            while not http.get("/api/ugvs/ugv1").json()["synced"]:
                if time.monotonic() > deadline:
                    raise TimeoutError("the UGV did not learn the server's clock in 30 s")
                time.sleep(0.1)
            goal = http.post(
                "/api/ugvs/ugv1/goal",
                json={"x": scene.goal_xy[0], "y": scene.goal_xy[1]},
                headers=system.auth,
            )
            goal.raise_for_status()
            t0 = time.monotonic()
            state = "navigating"
            while time.monotonic() - t0 < timeout_s and state in ACTIVE_STATES:
                time.sleep(0.5)
                state = http.get("/api/ugvs/ugv1").json()["state"]
            samples = completed_run(http, goal.json()["run_id"])["samples"]
    finally:
        system.stop()
    image = Camera(scene).frame(None)
    truth = np.array([(s["true_x"], s["true_y"]) for s in samples if s["true_x"] is not None])
    loaded = image_map(image, scene.geometry.size_m)
    assert loaded.geometry is not None
    first = next(s for s in samples if s["est_x"] is not None)
    plan = HarmonicPlanner(loaded.free, loaded.geometry).plan(
        (first["est_x"], first["est_y"]), scene.goal_xy
    )
    ref = plan.reference_path()
    errors = distances_to_path(truth, ref) if len(truth) else np.zeros(0)
    rtts = [s["rtt_s"] for s in samples if s["rtt_s"] is not None]
    return {
        "arrived": state == "arrived",
        "time_s": samples[-1]["t"] - samples[0]["t"] if samples else math.nan,
        "err_mean_cm": 100 * float(np.mean(errors)) if len(errors) else math.nan,
        "err_max_cm": 100 * float(np.max(errors)) if len(errors) else math.nan,
        "rtt_s": float(np.median(rtts)) if rtts else math.nan,
    }


def virtual_run(delay_s: float) -> dict[str, Any]:
    s = run(
        RunConfig(
            scene_by_name(MAIN_SCENE),
            delay_s=delay_s,
            jitter_s=JITTER_FRACTION * delay_s,
            gsm=GsmOptions(schedule=True, predict=True),
        )
    ).summary()
    return {
        "arrived": s["arrived"],
        "time_s": s["time_s"],
        "err_mean_cm": s["distance_error_cm"]["mean"],
        "err_max_cm": s["distance_error_cm"]["max"],
    }


def agree(real: dict[str, Any], virtual: dict[str, Any]) -> bool:
    mean_ok = abs(real["err_mean_cm"] - virtual["err_mean_cm"]) <= max(
        1.0, 0.5 * virtual["err_mean_cm"]
    )
    time_ok = abs(real["time_s"] - virtual["time_s"]) <= 0.25 * virtual["time_s"]
    return bool(real["arrived"] and virtual["arrived"] and mean_ok and time_ok)


def run_networked(out: Path, delays: tuple[float, ...] = DELAYS) -> str:
    lines = [
        "| delay (s) | runtime | arrived | time (s) | time / time at the first delay | "
        "mean error (cm) | max error (cm) | measured RTT (s) | agree |",
        "|---:|---|---|---:|---:|---:|---:|---:|---|",
    ]
    first: dict[str, float] = {}
    for d in delays:
        real, virtual = networked_run(d), virtual_run(d)
        ok = agree(real, virtual)
        first.setdefault("real", real["time_s"])
        first.setdefault("virtual", virtual["time_s"])
        lines.append(
            f"| {d} | processes + netem | {real['arrived']} | {real['time_s']:.1f} | "
            f"{real['time_s'] / first['real']:.2f} | "
            f"{real['err_mean_cm']:.2f} | {real['err_max_cm']:.2f} | "
            f"{real['rtt_s']:.3f} | {'yes' if ok else 'NO'} |"
        )
        lines.append(
            f"| {d} | virtual time | {virtual['arrived']} | {virtual['time_s']:.1f} | "
            f"{virtual['time_s'] / first['virtual']:.2f} | "
            f"{virtual['err_mean_cm']:.2f} | {virtual['err_max_cm']:.2f} | - | |"
        )
        print(lines[-2] + "\n" + lines[-1], flush=True)
    text = (
        "## delay --networked: real processes and proxies against virtual time\n\n"
        "Made by `ispace experiment delay --networked`; GSM with prediction, jitter 5 % "
        "of the delay. Agreement: both arrive, mean error within max(1 cm, 50 %), time "
        "within 25 %. The ratio is each runtime's time over its own at the first delay: "
        "what a slow link costs in time.\n\n" + "\n".join(lines) + "\n"
    )
    folder = out / "delay-networked"
    folder.mkdir(parents=True, exist_ok=True)
    (folder / "summary.md").write_text(text)
    return text
