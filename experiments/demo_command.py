"""``ispace demo``: the whole system as three local processes, driven to one goal.

It checks the goal first, on the same map the server will build from the scene's empty
workspace, so that a goal off the map or in an obstacle is refused before anything
starts. Then it starts the server, the UGV and the camera (``experiments.launcher``) on
free loopback ports with a random token, uploads the empty workspace, sets the goal,
and prints the progress and the final metrics. Its children are always stopped: at the
end, on Ctrl-C, and on SIGTERM or SIGHUP.
"""

from __future__ import annotations

import argparse
import bisect
import contextlib
import itertools
import math
import sys
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

from camera_sim.scene_files import (
    DEFAULT_SCENE,
    FLEET_SCENES,
    SCENARIO_HELP,
    scenario_argument,
    scenes_help,
)
from shared.errors import InvalidParameter

# The scenes (OpenCV), the launcher and the server's rules are imported where they are
# used: ``ispace demo --help`` loads none of them.
if TYPE_CHECKING:
    from camera_sim.scenes import Scene
    from experiments.launcher import LocalSystem
    from shared.scenario import Scenario

HELP = "run server, UGV and camera locally and drive to a goal"
FLEET_DEMO = "fleet-swap"
MAX_DEMO_UGVS = 4


def register(sub: Any) -> None:
    p = sub.add_parser(
        "demo",
        help=HELP,
        description=(
            "Start the server, the UGV and the camera as local processes (on free "
            "loopback ports, with a random token), upload the scene's empty workspace, "
            "drive the UGV to the goal and print its progress and the run's metrics. "
            "A scene or scenario with several UGVs starts one UGV process each and "
            "drives every one to its own goal. The goals are checked before anything "
            "starts. Exit status 0 when the UGVs arrive, 1 when one does not, 2 on a bad "
            "option or goal."
        ),
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scene", default=DEFAULT_SCENE, help=scenes_help())
    src.add_argument(
        "--scenario",
        type=scenario_argument,
        default=None,
        metavar="FILE|NAME",
        help=f"{SCENARIO_HELP}; its movers move in real time from the camera's start",
    )
    src.add_argument(
        "--ugvs",
        type=int,
        default=None,
        metavar="N",
        help=f"a fleet of N (2-{MAX_DEMO_UGVS}) UGVs under one camera, each with its own "
        f"marker, swapping the corners of the built-in {FLEET_DEMO} scene",
    )
    p.add_argument(
        "--goal", default=None, metavar="X,Y", help="goal in meters (default: the scene's)"
    )
    p.add_argument(
        "--timeout", type=float, default=180.0, help="give up after this, s (default 180)"
    )
    p.add_argument(
        "--delay",
        type=float,
        default=0.0,
        help="total added loop delay, s, injected by two netem proxies (half each; default 0)",
    )
    p.add_argument("--jitter", type=float, default=0.0, help="delay jitter, s (normal; default 0)")
    p.add_argument(
        "--stay",
        action="store_true",
        help="keep everything running after the run, to go on in the dashboard",
    )
    p.set_defaults(run=run_demo)


def parse_goal(text: str) -> tuple[float, float]:
    try:
        gx, gy = (float(v) for v in text.split(","))
    except ValueError:
        raise InvalidParameter(f"--goal must be X,Y in meters, got {text!r}") from None
    if not (math.isfinite(gx) and math.isfinite(gy)):
        raise InvalidParameter(f"--goal must be finite, got {text!r}")
    return gx, gy


def check_goal(scene: Scene, goal: tuple[float, float]) -> None:
    """Refuse a goal off the map or in an obstacle (or its safety margin), with the
    server's own rule on the map the server will build from the same image."""
    from camera_sim.camera import Camera
    from server.maps import image_map
    from server.planning.goal_check import goal_cell

    loaded = image_map(Camera(scene).empty_frame(), scene.geometry.size_m)
    assert loaded.geometry is not None
    goal_cell(loaded.free, loaded.geometry, goal)


def run_demo(args: argparse.Namespace) -> int:
    from camera_sim.scenes import scene_by_name, scene_from_scenario
    from experiments.launcher import LocalSystem, Stopped, stop_on_signals
    from shared.scenario import load_scenario

    if args.delay < 0 or args.jitter < 0 or not args.timeout > 0:
        raise InvalidParameter("--delay and --jitter must be >= 0 and --timeout > 0")
    fleet = fleet_scenario(args)
    if fleet is not None:
        return run_fleet_demo(args, *fleet)
    if args.scenario is not None:
        scene = scene_from_scenario(load_scenario(args.scenario))
    else:
        scene = scene_by_name(args.scene)
    goal = scene.goal_xy if args.goal is None else parse_goal(args.goal)
    check_goal(scene, goal)
    try:
        with stop_on_signals():
            system = LocalSystem(scene, args.delay, args.jitter, scenario=args.scenario)
            try:
                return drive(system, goal, args.timeout, args.stay)
            finally:
                system.stop()
    except Stopped as stopped:
        print(f"stopped by signal {stopped.signum}; the server, UGV and camera are stopped")
        return stopped.exit_status


def fleet_scenario(args: argparse.Namespace) -> tuple[Scenario, Path | None] | None:
    """The scenario of a fleet demo (and its file, if the user gave one): ``--ugvs N``,
    a built-in fleet ``--scene``, or a ``--scenario`` with several UGVs; None for one UGV."""
    from camera_sim.scenes import builtin_scenario
    from shared.scenario import load_scenario

    if args.ugvs is not None:
        if not 2 <= args.ugvs <= MAX_DEMO_UGVS:
            raise InvalidParameter(f"--ugvs must be 2 to {MAX_DEMO_UGVS}, got {args.ugvs}")
        spec = builtin_scenario(FLEET_DEMO)
        return spec.model_copy(update={"ugvs": spec.ugvs[: args.ugvs]}), None
    if args.scenario is not None:
        spec = load_scenario(args.scenario)
        if len(spec.ugvs) > 1:
            return spec, args.scenario
    elif args.scene in FLEET_SCENES:
        # The camera renders the built-in scene by its name: no file to pass it.
        return builtin_scenario(args.scene), None
    return None


def run_fleet_demo(args: argparse.Namespace, spec: Scenario, path: Path | None) -> int:
    """One UGV process per entry under one camera; each driven to its own goal."""
    from camera_sim.scenes import scene_from_scenario
    from experiments.launcher import LocalSystem, Stopped, fleet_of, stop_on_signals

    if args.goal is not None:
        raise InvalidParameter("--goal is for one UGV; a fleet's scenario gives each its goal")
    scene = scene_from_scenario(spec)
    for entry in spec.ugvs:
        check_goal(scene, (entry.goal[0], entry.goal[1]))
    try:
        with stop_on_signals():
            system = LocalSystem(scene, args.delay, args.jitter, scenario=path, ugvs=fleet_of(spec))
            try:
                return drive_fleet(system, spec, args.timeout, args.stay)
            finally:
                system.stop()
    except Stopped as stopped:
        print(f"stopped by signal {stopped.signum}; the server, UGVs and camera are stopped")
        return stopped.exit_status


def drive_fleet(system: LocalSystem, spec: Scenario, timeout_s: float, stay: bool) -> int:
    from experiments.launcher import completed_run
    from server.nav_states import ACTIVE_STATES

    base = system.base
    with system.client() as http:
        print(f"dashboard  {base}/#token={system.token}")
        print(f"server     {base} (API docs {base}/docs; logs in {system.work})", flush=True)
        workspace = system.prepare(http)
        print(
            f"workspace  {spec.name}: {100 * workspace['obstacle_fraction']:.1f} % obstacles, "
            f"{len(spec.ugvs)} UGVs with markers {', '.join(str(u.marker) for u in system.ugvs)}"
        )
        seen = [
            f"{u['id']} (marker {u['marker']}) at ({u['pose']['x']:.2f}, {u['pose']['y']:.2f})"
            for u in http.get("/api/ugvs").json()["ugvs"]
        ]
        print(f"seen       {', '.join(seen)}")  # by priority, as the server lists them
        runs: dict[str, int] = {}
        for entry in spec.ugvs:
            gx, gy = entry.goal
            r = http.post(f"/api/ugvs/{entry.id}/goal", json={"x": gx, "y": gy})
            if r.status_code != 202:
                print(f"goal of {entry.id} refused ({r.status_code}): {r.json().get('detail')}")
                return 2
            runs[entry.id] = r.json()["run_id"]
            print(f"goal       {entry.id} to ({gx:.2f}, {gy:.2f}) m, run {runs[entry.id]}")
        t0 = time.monotonic()
        states: dict[str, str] = {}
        while time.monotonic() - t0 < timeout_s:
            listed = http.get("/api/ugvs").json()["ugvs"]
            states = {u["id"]: u["state"] for u in listed if u["id"] in runs}
            cells = []
            for u in listed:
                if u["id"] not in runs:
                    continue
                dist = u["distance_to_goal_m"]
                cells.append(f"{u['id']} {u['state']:<10} {'-' if dist is None else f'{dist:.2f}'}")
            print(f"  {time.monotonic() - t0:5.1f} s  " + " | ".join(cells), flush=True)
            if not any(state in ACTIVE_STATES for state in states.values()):
                break
            time.sleep(1.0)
        goals = {entry.id: entry.goal for entry in spec.ugvs}
        samples: dict[str, list[dict[str, Any]]] = {}
        for ugv_id, run_id in runs.items():
            run = completed_run(http, run_id, timeout_s=5.0)
            samples[ugv_id] = run["samples"]
            metrics = run.get("metrics") or {}
            err = metrics.get("err_mean_cm")
            truth = [s for s in run["samples"] if s["true_x"] is not None]
            end = (
                ""
                if not truth
                else ", ends {:.2f} m from its goal".format(
                    math.dist((truth[-1]["true_x"], truth[-1]["true_y"]), goals[ugv_id])
                )
            )
            print(
                f"result     {ugv_id}: {run['end_state'] or 'running'}, "
                f"{len(run['samples'])} control steps"
                + ("" if err is None else f", distance to its ideal path mean {err:.2f} cm")
                + end
            )
        least = min(
            (
                closest_approach(samples[a], samples[b])
                for a, b in itertools.combinations(samples, 2)
            ),
            default=math.inf,
        )
        if math.isfinite(least):
            print(f"fleet      closest approach of two UGVs {least:.2f} m (true centres)")
        if stay:
            print(f"staying up: the dashboard is {base}/#token={system.token} (Ctrl-C ends)")
            with contextlib.suppress(KeyboardInterrupt):
                while True:
                    time.sleep(1.0)
        return 0 if all(state == "arrived" for state in states.values()) else 1


def closest_approach(a: list[dict[str, Any]], b: list[dict[str, Any]]) -> float:
    """The least distance between two UGVs' true centres in their runs' samples (the
    truth comes with each acknowledgement), each sample of ``a`` against the samples of
    ``b`` next to it in time; inf without truth."""
    b = sorted((s for s in b if s["true_x"] is not None), key=lambda s: s["t"])
    times = [s["t"] for s in b]
    least = math.inf
    for s in a:
        if s["true_x"] is None or not b:
            continue
        k = min(bisect.bisect_left(times, s["t"]), len(b) - 1)
        for o in b[max(0, k - 1) : k + 1]:
            least = min(least, math.hypot(s["true_x"] - o["true_x"], s["true_y"] - o["true_y"]))
    return least


def drive(system: LocalSystem, goal: tuple[float, float], timeout_s: float, stay: bool) -> int:
    from experiments.launcher import completed_run, wait_for
    from server.nav_states import ACTIVE_STATES

    scene, base = system.scene, system.base
    with system.client() as http:
        wait_for(lambda: http.get("/healthz").status_code == 200, 30, "the server")
        print(f"dashboard  {base}/#token={system.token}")
        print(
            f"server     {base} (API docs {base}/docs, metrics {base}/metrics; "
            f"logs in {system.work})",
            flush=True,
        )
        workspace = system.prepare(http)
        print(f"workspace  {scene.name}: {100 * workspace['obstacle_fraction']:.1f} % obstacles")
        r = http.post("/api/ugvs/ugv1/goal", json={"x": goal[0], "y": goal[1]}, headers=system.auth)
        if r.status_code != 202:
            print(f"goal refused ({r.status_code}): {r.json().get('detail')}", file=sys.stderr)
            return 2
        plan = r.json()
        print(
            f"goal       ({goal[0]:.2f}, {goal[1]:.2f}) m, path {plan['path_length_m']:.2f} m,"
            f" run {plan['run_id']}"
        )
        t0 = time.monotonic()
        status: dict[str, Any] = {}
        while time.monotonic() - t0 < timeout_s:
            status = http.get("/api/ugvs/ugv1").json()
            rtt = status["rtt_s"]
            dist = status["distance_to_goal_m"]
            live = status.get("live") or {}
            print(
                f"  {time.monotonic() - t0:5.1f} s  {status['state']:<11} "
                f"to goal {dist if dist is None else f'{dist:.2f} m'}  "
                f"rtt {'-' if rtt is None else f'{1e3 * rtt:.1f} ms'}  "
                f"gain {status['gain']:.2f}"
                + (
                    f"  movers {len(live['movers'])}, replans {live['replans']}"
                    if live.get("replans") or live.get("movers")
                    else ""
                ),
                flush=True,
            )
            if status["state"] not in ACTIVE_STATES:
                break
            time.sleep(1.0)
        done = status.get("state") not in ACTIVE_STATES
        run = completed_run(http, plan["run_id"], timeout_s=5.0 if done else 0.0)
        report(run, time.monotonic() - t0)
        if stay:
            print(
                f"staying up: the dashboard is {base}/#token={system.token} (Ctrl-C ends)",
                flush=True,
            )
            with contextlib.suppress(KeyboardInterrupt):
                while True:
                    time.sleep(1.0)
        return 0 if status.get("state") == "arrived" else 1


def report(run: dict[str, Any], elapsed: float) -> None:
    samples = [s for s in run["samples"] if s["true_x"] is not None and s["est_x"] is not None]
    errors = [math.hypot(s["est_x"] - s["true_x"], s["est_y"] - s["true_y"]) for s in samples]
    path = sum(
        math.hypot(b["true_x"] - a["true_x"], b["true_y"] - a["true_y"])
        for a, b in itertools.pairwise(samples)
    )
    rtts = sorted(s["rtt_s"] for s in run["samples"] if s["rtt_s"] is not None)
    metrics = run.get("metrics") or {}
    print(
        f"result     {run['end_state'] or 'running'} after {elapsed:.1f} s; "
        f"{len(run['samples'])} control steps stored"
    )
    if samples:
        print(
            # The estimate is of the frame's capture; the truth comes with the command's
            # acknowledgement, a loop delay later: under injected delay the gap is mostly
            # how far the UGV drove in between, not a localization error.
            f"path       {path:.2f} m driven; estimate at capture vs truth at apply: mean "
            f"{100 * sum(errors) / len(errors):.2f} cm, max {100 * max(errors):.2f} cm"
        )
    if metrics.get("err_max_cm") is not None:
        print(
            f"tracking   distance to the ideal path ({metrics['scored_on']}): mean "
            f"{metrics['err_mean_cm']:.2f} cm, max {metrics['err_max_cm']:.2f} cm"
        )
    if rtts:
        print(
            f"network    round trip p50 {1e3 * rtts[len(rtts) // 2]:.1f} ms, "
            f"max {1e3 * rtts[-1]:.1f} ms"
        )
