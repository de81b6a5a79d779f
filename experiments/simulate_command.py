"""``ispace simulate``: one closed-loop run in virtual time, with the paper's metrics.

ispace simulate [--scene NAME | --scenario FILE | --workspace IMG [--truth-mask MASK]]
                [--start X,Y,THETA_DEG] [--goal X,Y] [--delay S]
                [--lookahead fixed:N | dynamic] [--gsm VARIANT] [--seed N] [--json]
                [--plot OUT.png] [--static-map]

By default it runs the loop as the server does (``--gsm`` defaults to what the
server's settings default to: GSM with prediction), so that a simulated run and a
networked one are of the same loop.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import math
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Any

from camera_sim.scene_files import (
    DEFAULT_SCENE,
    SCENARIO_HELP,
    scenario_argument,
    scenes_help,
)
from experiments.arguments import floats, number, pose, seed, writable_path
from experiments.choices import GSM_VARIANTS, LINK_CASES
from server.settings import ServerSettings
from shared.errors import (
    GoalOutOfBounds,
    InvalidParameter,
    StartOccupied,
    StartOutOfBounds,
    UnreadableInput,
)

# The simulation, the scenes and the server's controller are imported where they are
# used: ``ispace simulate --help`` loads none of them (nor numba, SciPy or OpenCV).
if TYPE_CHECKING:
    import numpy as np

    from camera_sim.scenes import Scene
    from experiments.run_types import RunConfig
    from server.control.quadratic import QuadraticParams
    from shared.scenario import Scenario
    from ugv_client.kinematics import UGVParams


def register(sub: Any) -> None:
    p = sub.add_parser(
        "simulate",
        help="run the closed loop (camera, server, UGV) in virtual time",
        description="Simulate one run of the paper's loop with network delay; world meters.",
    )
    src = p.add_mutually_exclusive_group()
    src.add_argument("--scene", default=None, help=scenes_help())
    src.add_argument("--scenario", type=scenario_argument, metavar="FILE|NAME", help=SCENARIO_HELP)
    src.add_argument("--workspace", type=Path, help="your own workspace image (PNG/JPEG)")
    p.add_argument("--truth-mask", type=Path, help="grayscale image, non-zero = obstacle")
    p.add_argument(
        "--workspace-size",
        type=floats(2, "x"),
        default=(4.0, 3.0),
        metavar="XxY",
        help="the workspace image's extent in meters (default 4.0x3.0)",
    )
    p.add_argument(
        "--start", type=pose, help="X,Y,THETA_DEG, the heading within a turn (default: the scene's)"
    )
    p.add_argument("--goal", type=floats(2, ","), help="X,Y (default: the scene's)")
    # Half the loop delay goes on each link, and a link takes at most 60 s.
    p.add_argument(
        "--delay", type=number(0.0, 120.0), default=0.1, help="total added loop delay, s"
    )
    p.add_argument(
        "--jitter", type=number(0.0, 120.0), default=0.0, help="delay jitter, s (normal)"
    )
    p.add_argument(
        "--link",
        choices=LINK_CASES,
        default="split",
        help="where the delay is: split evenly between the camera and the command link "
        "(default), or all on one of them (the command link: each way)",
    )
    p.add_argument("--lookahead", default="dynamic", help="'dynamic' (eq. 8) or 'fixed:N'")
    p.add_argument(
        "--gsm",
        choices=["off", *GSM_VARIANTS],
        default=SERVER_GSM,
        help=f"Gain Scheduler Middleware variant (default {SERVER_GSM}, as the server runs)",
    )
    p.add_argument(
        "--seed", type=seed, default=0, help="seed of the camera, UGV and delay noise (default 0)"
    )
    p.add_argument(
        "--max-time",
        type=number(0.0, 86_400.0, open_low=True),
        default=120.0,
        help="give up after this, s of simulated time (default 120)",
    )
    p.add_argument(
        "--static-map",
        action="store_true",
        help="plan on the empty workspace's map alone, never on what frames show "
        "(the paper's frozen world)",
    )
    p.add_argument(
        "--perspective",
        action="store_true",
        help="see the workspace through a tilted camera (a trapezoid), each frame rectified "
        "with the mount's calibration, as with a real camera and --calibration",
    )
    drift = p.add_argument_group(
        "model mismatch", "make the UGV drive unlike the model the server's predictor assumes"
    )
    drift.add_argument(
        "--ugv-lag-scale",
        type=number(0.0, 3.0, open_low=True),
        default=1.0,
        help="the UGV's true motor lag over the modelled one (default 1)",
    )
    drift.add_argument(
        "--ugv-speed-scale",
        type=number(0.0, 2.0, open_low=True),
        default=1.0,
        help="the UGV's true wheel speed over the commanded one (default 1)",
    )
    drift.add_argument(
        "--ugv-slip-noise",
        type=number(0.0, 0.5),
        default=0.0,
        help="std of each wheel's slowly varying relative slip (default 0)",
    )
    busy = p.add_argument_group(
        "a busy server", "make the live world's re-solves lag, as on a loaded machine"
    )
    busy.add_argument(
        "--world-lag",
        type=number(0.0, 10.0),
        default=0.0,
        help="each frame's live-world job (its re-solve) lands this many seconds later "
        "(default 0: within its frame)",
    )
    busy.add_argument(
        "--no-peer-guard",
        action="store_true",
        help="do not hold a command that would drive into another UGV (the guard "
        "against plans that lag)",
    )
    p.add_argument("--json", action="store_true", help="print one JSON object")
    p.add_argument("--plot", type=writable_path, help="draw the ideal and actual paths to this PNG")
    p.set_defaults(run=run_command)


def server_gsm() -> str:
    """The GSM variant the server runs with its default settings: with ``gsm`` off it
    runs none, whatever ``predict`` says; with it on, prediction as ``predict`` says."""
    fields = ServerSettings.model_fields
    schedule, predict = bool(fields["gsm"].default), bool(fields["predict"].default)
    if not schedule:
        return "off"
    return next(name for name, parts in GSM_VARIANTS.items() if parts == (True, predict))


SERVER_GSM = server_gsm()


def parse_lookahead(text: str) -> QuadraticParams:
    from server.control.quadratic import QuadraticParams

    if text == "dynamic":
        return QuadraticParams(lookahead="dynamic")
    if text.startswith("fixed:"):
        try:
            steps = int(text.split(":", 1)[1])
        except ValueError:
            steps = 0
        if steps >= 1:
            return QuadraticParams(lookahead="fixed", fixed_steps=steps)
    raise InvalidParameter(f"--lookahead must be 'dynamic' or 'fixed:N' with N >= 1, got {text!r}")


def chosen_scenario(args: argparse.Namespace) -> Scenario | None:
    """The scenario of ``--scenario`` or of a built-in ``--scene``, read and checked
    first, before the simulation is even imported; None with ``--workspace``."""
    from camera_sim.scene_files import builtin_path
    from shared.scenario import load_scenario

    if args.workspace is not None:
        return None
    if args.scenario is not None:
        return load_scenario(args.scenario)
    name = args.scene or DEFAULT_SCENE
    path = builtin_path(name)
    if path is None:
        from camera_sim.scenes import builtin_scenario

        return builtin_scenario(name)  # refused, naming the built-in scenes
    return load_scenario(path)


def build_scene(args: argparse.Namespace, spec: Scenario | None = None) -> Scene:
    from camera_sim.scenes import scene_from_scenario, user_workspace
    from server.maps import read_bytes
    from shared.images import decode_image

    if args.workspace is None:
        if args.truth_mask is not None:
            raise InvalidParameter("--truth-mask goes with --workspace")
        spec = spec if spec is not None else chosen_scenario(args)
        assert spec is not None  # None only with --workspace
        return scene_from_scenario(spec)
    if args.start is None or args.goal is None:
        raise InvalidParameter("--start and --goal are required with --workspace")
    image = decode_image(read_bytes(args.workspace))
    mask = None
    if args.truth_mask is not None:
        raw = decode_image(read_bytes(args.truth_mask))
        mask = (raw if raw.ndim == 2 else raw.max(axis=2)) > 0
    start = (args.start[0], args.start[1], math.radians(args.start[2]))
    return user_workspace(
        args.workspace.stem, image, mask, args.workspace_size, start, (args.goal[0], args.goal[1])
    )


def run_command(args: argparse.Namespace) -> int:
    if args.delay < 0 or args.jitter < 0 or args.max_time <= 0:
        raise InvalidParameter("--delay and --jitter must be >= 0 and --max-time > 0")
    # The scenario first: a bad one is refused before the simulation is loaded.
    spec = chosen_scenario(args)
    fleet = fleet_spec(args, spec)
    controller = parse_lookahead(args.lookahead)
    if fleet is not None:
        return run_fleet_command(args, fleet, controller)

    from experiments.harness import run
    from experiments.scoring import Clearance
    from ugv_client.kinematics import UGVParams

    scene = build_scene(args, spec)
    start = scene.start
    if args.start is not None:
        start = (args.start[0], args.start[1], math.radians(args.start[2]))
    goal = (args.goal[0], args.goal[1]) if args.goal is not None else scene.goal_xy
    w_m, h_m = scene.geometry.size_m
    if not (0 <= goal[0] < w_m and 0 <= goal[1] < h_m):
        raise GoalOutOfBounds(
            f"goal ({goal[0]:.3f}, {goal[1]:.3f}) m is off the {w_m:.2f} x {h_m:.2f} m workspace"
        )
    if not (0 <= start[0] < w_m and 0 <= start[1] < h_m):
        raise StartOutOfBounds(
            f"start ({start[0]:.3f}, {start[1]:.3f}) m is off the {w_m:.2f} x {h_m:.2f} m workspace"
        )
    if Clearance(scene, UGVParams().radius_m)(start[0], start[1]) < 0:
        raise StartOccupied(
            f"the UGV at ({start[0]:.3f}, {start[1]:.3f}) m would overlap an obstacle or a wall"
        )
    config = run_config(args, scene, controller)
    result = run(dataclasses.replace(config, start=start, goal_xy=goal))
    if result.final_state == "idle" and result.error:
        # The planner refused the goal (inside an obstacle or its margin): say why.
        print(f"ispace simulate: error: {result.error}", file=sys.stderr)
        return 2
    if args.plot is not None:
        from experiments.plots import plot_run

        try:
            plot_run(dataclasses.replace(scene, start=start, goal_xy=goal), result, args.plot)
        except OSError as exc:  # a full disk, or the folder gone meanwhile
            raise UnreadableInput(
                f"{args.plot}: cannot be written ({exc.strerror or exc})"
            ) from None
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
    else:
        print(_human(scene, start, goal, args, summary, result.reference_path))
    return 0


def run_config(args: argparse.Namespace, scene: Scene, controller: QuadraticParams) -> RunConfig:
    """The harness's configuration from the command's options."""
    from camera_sim.perspective import Perspective
    from experiments.run_types import RunConfig
    from server.control.gsm import GsmOptions

    gsm = None if args.gsm == "off" else GsmOptions.from_variant(GSM_VARIANTS[args.gsm])
    return RunConfig(
        scene,
        delay_s=args.delay,
        jitter_s=args.jitter,
        controller=controller,
        gsm=gsm,
        seed=args.seed,
        max_time_s=args.max_time,
        live=not args.static_map,
        mount=Perspective.tilted() if args.perspective else None,
        link=args.link,
        ugv=ugv_params(args),
        world_lag_s=args.world_lag,
        peer_guard=not args.no_peer_guard,
    )


def ugv_params(args: argparse.Namespace) -> UGVParams:
    """The simulated UGV, as the model-mismatch options make it differ from its model."""
    from ugv_client.kinematics import UGVParams

    return UGVParams(
        lag_scale=args.ugv_lag_scale,
        speed_scale=args.ugv_speed_scale,
        slip_noise=args.ugv_slip_noise,
    )


def fleet_spec(args: argparse.Namespace, spec: Scenario | None) -> Scenario | None:
    """The scenario when it has several UGVs (a file's, or a built-in fleet scene's)."""
    if spec is None or len(spec.ugvs) < 2:
        return None
    if args.start is not None or args.goal is not None or args.plot is not None:
        raise InvalidParameter(
            "--start, --goal and --plot are for one UGV; a scenario with several gives "
            "each its start and goal"
        )
    if args.perspective:
        raise InvalidParameter("--perspective is for one UGV: the fleet's camera looks down")
    return spec


def run_fleet_command(args: argparse.Namespace, spec: Scenario, controller: QuadraticParams) -> int:
    """Every UGV of the scenario at once (:mod:`experiments.harness`)."""
    from camera_sim.scenes import scene_from_scenario
    from experiments.harness import run_fleet

    result = run_fleet(spec, run_config(args, scene_from_scenario(spec), controller))
    summary = result.summary()
    if args.json:
        print(json.dumps(summary))
        return 0
    lines = [
        f"scenario  {spec.name}: {len(spec.ugvs)} UGVs under one camera",
        f"network   {args.delay:.2f} s added loop delay ({LINK_TEXT[args.link]}), "
        f"look-ahead {args.lookahead}, GSM {args.gsm}, seed {args.seed}",
        *_busy_lines(args),
        f"outcome   {'all arrived' if summary['arrived'] else 'not all arrived'}; "
        f"{summary['ugv_collisions']} UGV-UGV contacts"
        + ("; a collision" if summary["collided"] else ""),
        f"time      {summary['time_s']:.2f} s simulated in {summary['wall_s']:.2f} s of wall time",
    ]
    for ugv_id, s in summary["ugvs"].items():
        err = s["distance_error_cm"]
        lines.append(
            f"{ugv_id:<9} {s['final_state']:<11} {s['time_s']:6.2f} s, "
            f"{s['path_length_m']:.2f} m, yielded {s['yielding_s']:.1f} s, "
            f"blocked {s['blocked_s']:.1f} s, error mean {err['mean']:.2f} cm"
            + (f": {s['error']}" if s["error"] else "")
        )
    print("\n".join(lines))
    return 0


def _busy_lines(args: argparse.Namespace) -> list[str]:
    """What the options of a busy server change, when they change anything."""
    said = []
    if args.world_lag > 0:
        said.append(f"re-solves land {args.world_lag:g} s late")
    if args.no_peer_guard:
        said.append("no peer guard")
    return [f"server    {'; '.join(said)}"] if said else []


def _human(
    scene: Scene,
    start: tuple[float, float, float],
    goal: tuple[float, float],
    args: argparse.Namespace,
    s: dict[str, Any],
    ref: np.ndarray,
) -> str:
    err = s["distance_error_cm"]
    lines = [
        f"scene     {scene.name}: start ({start[0]:.2f}, {start[1]:.2f}) m at "
        f"{math.degrees(start[2]):.0f} deg, goal ({goal[0]:.2f}, {goal[1]:.2f}) m",
        f"network   {args.delay:.2f} s added loop delay ({LINK_TEXT[args.link]}), "
        f"look-ahead {args.lookahead}, GSM {args.gsm}, seed {args.seed}",
        *_busy_lines(args),
        f"outcome   {s['final_state']}" + (f": {s['error']}" if s["error"] else ""),
        f"time      {s['time_s']:.2f} s simulated in {s['wall_s']:.2f} s of wall time",
        f"path      {s['path_length_m']:.2f} m driven; ideal path {_length(ref):.2f} m",
        f"error     distance to the ideal path: mean {err['mean']:.2f} cm, median "
        f"{err['median']:.2f} cm, max {err['max']:.2f} cm",
        f"clearance {s['min_clearance_cm']:.1f} cm at the closest"
        + (" (collision)" if s["collided"] else "")
        + (" (a mover ran into the stopped UGV)" if s["struck"] else ""),
    ]
    if scene.movers or s["replans"]:
        ms = s["replan_ms"]
        lines.append(
            f"live      {s['replans']} replans"
            + (
                f" (re-solve p50 {ms['p50']:.1f} ms, p95 {ms['p95']:.1f} ms)"
                if s["replans"]
                else ""
            )
            + f"; blocked {s['blocked_s']:.1f} s"
        )
    drive = ugv_params(args)
    if not drive.matches_model:
        lines.insert(
            2,
            f"UGV       unlike its model: motor lag x{drive.lag_scale:g}, speed "
            f"x{drive.speed_scale:g}, slip noise {drive.slip_noise:g}",
        )
    if s["prediction_error_cm"] is not None:
        pe = s["prediction_error_cm"]
        lines.append(
            f"predict   pose predicted vs later seen: mean {pe['mean']:.2f} cm, "
            f"worst {pe['max']:.2f} cm"
        )
    if args.plot is not None:
        lines.append(f"plot      {args.plot}")
    return "\n".join(lines)


LINK_TEXT = {
    "split": "half on each link",
    "camera": "all on the camera link",
    "command": "all on the command link, each way",
}


def _length(path: np.ndarray) -> float:
    import numpy as np

    return float(np.sum(np.hypot(*np.diff(path, axis=0).T))) if len(path) > 1 else 0.0
