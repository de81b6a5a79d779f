"""``ispace server``, ``ispace ugv`` and ``ispace camera``: the three processes."""

from __future__ import annotations

import argparse
import gc
import math
from pathlib import Path
from typing import Any

from shared.errors import InvalidParameter


def register(sub: Any) -> None:
    s = sub.add_parser("server", help="run the controller server (FastAPI + WebSockets)")
    s.add_argument("--host", default=None, help="bind address (default 127.0.0.1)")
    s.add_argument("--port", type=int, default=None, help="port (default 8000)")
    s.add_argument("--db", type=Path, default=None, help="SQLite run store path")
    s.set_defaults(run=run_server)

    u = sub.add_parser("ugv", help="run the simulated UGV")
    u.add_argument("--server", default=None, help="server WebSocket base, ws://HOST:PORT")
    u.add_argument("--id", default=None, help="UGV id (default ugv1)")
    u.add_argument("--truth-port", type=int, default=None, help="port of the true-pose endpoint")
    u.add_argument("--start", default=None, help="X,Y,THETA_DEG start pose")
    u.add_argument("--seed", type=int, default=None)
    u.set_defaults(run=run_ugv)

    c = sub.add_parser("camera", help="run the simulated overhead camera")
    c.add_argument("--server", default=None, help="server WebSocket base, ws://HOST:PORT")
    c.add_argument("--ugv-truth", default=None, help="the UGV's true-pose WebSocket URL")
    c.add_argument("--scene", default=None)
    c.add_argument("--workspace", type=Path, default=None)
    c.add_argument("--seed", type=int, default=None)
    c.add_argument(
        "--clock-offset",
        type=float,
        default=None,
        help="run the camera's clock this many seconds ahead of the host's (tests clock sync)",
    )
    c.set_defaults(run=run_camera)


def freeze_startup_heap() -> None:
    """Move everything allocated so far (modules, compiled code, tables) out of the
    garbage collector's sight, so that a full collection walks only what the process
    allocates while it serves. Full collections over the start-up heap took 40-80 ms
    here (server, UGV and camera alike): a stall, were one to fall inside a run."""
    gc.collect()
    gc.freeze()


def _given(args: argparse.Namespace, **names: str) -> dict[str, Any]:
    return {
        key: getattr(args, attr) for key, attr in names.items() if getattr(args, attr) is not None
    }


def run_server(args: argparse.Namespace) -> int:
    import uvicorn

    from server.app import create_app
    from server.settings import load_settings
    from server.store import RunStore
    from server.ws_protocol import BoundedWebSocketProtocol
    from shared.wire import MAX_FRAME_BYTES

    settings = load_settings(**_given(args, host="host", port="port", db_path="db"))
    if not settings.token:
        raise InvalidParameter("set ISPACE_TOKEN: the server refuses to run without a token")
    RunStore(settings.db_path).close()  # an unusable store is one clear line, here
    app = create_app(settings)
    freeze_startup_heap()
    uvicorn.run(
        app,
        host=settings.host,
        port=settings.port,
        ws_max_size=MAX_FRAME_BYTES + 64,
        log_level="warning",
        ws=BoundedWebSocketProtocol,
    )
    return 0


def run_ugv(args: argparse.Namespace) -> int:
    from ugv_client.process import UGVSettings, main

    extra = _given(args, server="server", id="id", truth_port="truth_port", seed="seed")
    if args.start is not None:
        try:
            x, y, theta = (float(v) for v in args.start.split(","))
        except ValueError:
            raise InvalidParameter(f"--start must be X,Y,THETA_DEG, got {args.start!r}") from None
        if not all(math.isfinite(v) for v in (x, y, theta)):
            raise InvalidParameter("--start values must be finite")
        extra.update(start_x=x, start_y=y, start_theta_deg=theta)
    settings = UGVSettings(**extra)
    freeze_startup_heap()
    main(settings)
    return 0


def run_camera(args: argparse.Namespace) -> int:
    from camera_sim.process import CameraSettings, load_scene, main

    settings = CameraSettings(
        **_given(
            args,
            server="server",
            ugv_truth="ugv_truth",
            scene="scene",
            workspace="workspace",
            seed="seed",
            clock_offset_s="clock_offset",
        )
    )
    load_scene(settings)  # a bad scene or image fails here, with its reason
    freeze_startup_heap()
    main(settings)
    return 0
