"""``ispace ugv``: the simulated UGV's command line.

Only the options are defined here, and the settings they fill (``ugv_client.settings``,
whose fields the help lists as environment variables); the process
(``ugv_client.process``, with its websockets and kinematics) is imported when the
command runs, so ``ispace ugv --help`` loads nothing else.
"""

from __future__ import annotations

import argparse
import math
from typing import Any

from shared.errors import InvalidParameter
from shared.settings_help import EpilogFormatter, environment_epilog
from ugv_client.settings import UGVSettings

HELP = "run the simulated UGV (kinematics, command intake, true-pose endpoint)"


def register(sub: Any) -> None:
    u = sub.add_parser(
        "ugv",
        help=HELP,
        description=(
            "Run the simulated differential-drive UGV. It connects to the server's "
            "/ws/ugv/ID endpoint with the token in ISPACE_TOKEN, executes the newest valid "
            "command at 100 Hz, acknowledges each one, and stops by itself when commands "
            "stop. Its true pose (simulation only, for the camera) is published on "
            "ws://127.0.0.1:TRUTH_PORT. A lost link is retried; a refused token ends it "
            "(exit status 2). Every setting can also be given in the environment, as "
            "listed below."
        ),
        epilog=environment_epilog(UGVSettings),
        formatter_class=EpilogFormatter,
    )
    u.add_argument(
        "--server",
        default=None,
        help="the server, ws://HOST:PORT or http://HOST:PORT (default ws://127.0.0.1:8000)",
    )
    u.add_argument("--id", default=None, help="this UGV's id on the server (default ugv1)")
    u.add_argument(
        "--truth-port",
        type=int,
        default=None,
        help="port of the true-pose WebSocket the camera follows (default 8001; 0 = any free)",
    )
    u.add_argument(
        "--start",
        default=None,
        metavar="X,Y,THETA_DEG",
        help="start pose: meters and degrees (default 0.3,0.3,0)",
    )
    u.add_argument(
        "--seed", type=int, default=None, help="seed of the wheel-speed noise (default 0)"
    )
    u.add_argument(
        "--marker",
        type=int,
        default=None,
        metavar="N",
        help="the ArUco marker (DICT_4X4_50, 0-15) on its top, for a fleet under one "
        "camera (default: none, the single UGV's disc marking)",
    )
    drift = u.add_argument_group(
        "model mismatch", "make this UGV drive unlike the model the server's predictor assumes"
    )
    drift.add_argument(
        "--lag-scale", type=float, default=None, help="true motor lag / nominal (default 1)"
    )
    drift.add_argument(
        "--speed-scale", type=float, default=None, help="true wheel speed / commanded (default 1)"
    )
    drift.add_argument(
        "--slip-noise",
        type=float,
        default=None,
        help="std of each wheel's slowly varying relative slip (default 0)",
    )
    u.set_defaults(run=run)


def start_pose(text: str) -> dict[str, float]:
    try:
        x, y, theta = (float(v) for v in text.split(","))
    except ValueError:
        raise InvalidParameter(f"--start must be X,Y,THETA_DEG, got {text!r}") from None
    if not all(math.isfinite(v) for v in (x, y, theta)):
        raise InvalidParameter("--start values must be finite")
    return {"start_x": x, "start_y": y, "start_theta_deg": theta}


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from shared.startup import freeze_startup_heap, given, invalid_settings
    from ugv_client.process import main

    extra = given(
        args,
        server="server",
        id="id",
        truth_port="truth_port",
        seed="seed",
        marker="marker",
        lag_scale="lag_scale",
        speed_scale="speed_scale",
        slip_noise="slip_noise",
    )
    if args.start is not None:
        extra.update(start_pose(args.start))
    try:
        settings = UGVSettings(**extra)
    except ValidationError as err:
        raise invalid_settings(err) from None
    freeze_startup_heap()
    main(settings)
    return 0
