"""``ispace camera``: the simulated overhead camera's command line.

Only the options are defined here; the process (``camera_sim.process``, with its
websockets) is imported when the command runs.
"""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

HELP = "run the simulated overhead camera, or save its view of the empty workspace"


def register(sub: Any) -> None:
    from camera_sim.scenes import DEFAULT_SCENE, SCENES

    c = sub.add_parser(
        "camera",
        help=HELP,
        description=(
            "Run the simulated overhead camera. It follows the UGV's true pose (from "
            "--ugv-truth), renders the scene at 15 fps and streams JPEG frames to the "
            "server's /ws/camera endpoint with the token in ISPACE_TOKEN. A lost link is "
            "retried; a refused token ends it (exit status 2). With --save-frame it only "
            "writes the scene's empty workspace, as it sees it, to a file and exits: the "
            "image to upload as the workspace (PUT /api/workspace). Every option can also "
            "be set as ISPACE_CAMERA_<NAME>."
        ),
    )
    c.add_argument(
        "--server",
        default=None,
        help="the server, ws://HOST:PORT or http://HOST:PORT (default ws://127.0.0.1:8000)",
    )
    c.add_argument(
        "--ugv-truth",
        default=None,
        help="the UGV's true-pose WebSocket, ws://HOST:PORT (default ws://127.0.0.1:8001)",
    )
    c.add_argument(
        "--scene",
        default=None,
        help=f"the built-in scene to render: {', '.join(SCENES)} (default {DEFAULT_SCENE})",
    )
    c.add_argument(
        "--scenario",
        type=Path,
        default=None,
        metavar="FILE",
        help="render this scenario file (JSON), its movers moving in real time from the "
        "camera's start",
    )
    c.add_argument(
        "--scenario-epoch",
        type=float,
        default=None,
        metavar="UNIX_S",
        help="the wall-clock time that is the scenario's t = 0 (default: the camera's start)",
    )
    c.add_argument(
        "--workspace",
        type=Path,
        default=None,
        metavar="IMG",
        help="render this empty-workspace image (PNG/JPEG, 4 x 3 m) instead of a scene",
    )
    c.add_argument("--seed", type=int, default=None, help="seed of the sensor noise (default 0)")
    c.add_argument(
        "--clock-offset",
        type=float,
        default=None,
        metavar="S",
        help="run the camera's clock this many seconds ahead of the host's (tests clock sync)",
    )
    c.add_argument(
        "--save-frame",
        type=Path,
        default=None,
        metavar="PATH",
        help="write the empty workspace (no UGV in view) to PATH (.png or .jpg) and exit",
    )
    c.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from camera_sim.process import CameraSettings, load_scene, main, save_empty_frame
    from shared.startup import freeze_startup_heap, given, invalid_settings

    try:
        settings = CameraSettings(
            **given(
                args,
                server="server",
                ugv_truth="ugv_truth",
                scene="scene",
                workspace="workspace",
                scenario="scenario",
                scenario_epoch="scenario_epoch",
                seed="seed",
                clock_offset_s="clock_offset",
            )
        )
    except ValidationError as err:
        raise invalid_settings(err) from None
    if args.save_frame is not None:
        width, height = save_empty_frame(settings, args.save_frame)
        source = settings.scenario or settings.workspace or f"scene {settings.scene}"
        print(f"wrote {args.save_frame}: the empty workspace of {source}, {width}x{height} px")
        return 0
    load_scene(settings)  # a bad scene or image fails here, with its reason
    freeze_startup_heap()
    main(settings)
    return 0
