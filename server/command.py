"""``ispace server``: the controller server's command line.

Only the options are defined here (with the defaults the settings give); FastAPI,
uvicorn and the runtime are imported when the command runs. Once uvicorn listens, the
server prints one line saying where, where its run store is, and that it is ready.
"""

from __future__ import annotations

import argparse
import logging
import sys
from pathlib import Path
from typing import Any

from server.settings import ServerSettings
from shared.errors import InvalidParameter

HELP = "run the controller server (FastAPI + WebSockets; vision, planning, control)"
STARTUP_FAILURE = 3  # uvicorn's status when it cannot start (a port in use, say)


def register(sub: Any) -> None:
    fields = ServerSettings.model_fields
    host, port, db = (fields[name].default for name in ("host", "port", "db_path"))
    s = sub.add_parser(
        "server",
        help=HELP,
        description=(
            "Run the controller server: the dashboard (/), the HTTP API (/api, docs at "
            "/docs), Prometheus metrics (/metrics) and the WebSocket endpoints of the "
            "camera (/ws/camera), the UGVs (/ws/ugv/ID) and the dashboard (/ws/telemetry). "
            "It needs a token: set ISPACE_TOKEN (every /api route and WebSocket requires "
            f"it). Runs are stored in SQLite, by default in ./{db} (ISPACE_SERVER_DB_PATH). "
            "Every setting can also be given as ISPACE_SERVER_<NAME>, such as "
            "ISPACE_SERVER_GSM=false. It prints one line when it is ready."
        ),
    )
    s.add_argument(
        "--host", default=None, help=f"bind address (default {host}; ISPACE_SERVER_HOST)"
    )
    s.add_argument(
        "--port",
        type=int,
        default=None,
        help=f"port (default {port}; 0 = any free one; ISPACE_SERVER_PORT)",
    )
    s.add_argument(
        "--db",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"the SQLite run store (default ./{db}; ISPACE_SERVER_DB_PATH)",
    )
    s.add_argument(
        "--foxglove-port",
        type=int,
        default=None,
        metavar="PORT",
        help="also serve the Foxglove WebSocket protocol on PORT, for Foxglove's panels "
        "(default off; ISPACE_SERVER_FOXGLOVE_PORT; see docs/foxglove.md)",
    )
    s.add_argument(
        "--foxglove-origin",
        action="append",
        default=None,
        metavar="ORIGIN",
        help="a browser Origin the Foxglove port also takes, such as "
        "https://app.foxglove.dev (repeatable; ISPACE_SERVER_FOXGLOVE_ORIGINS, "
        "comma-separated); a viewer always needs ?token=$ISPACE_TOKEN in its URL",
    )
    s.add_argument(
        "--foxglove-public",
        action="store_true",
        default=None,
        help="allow the Foxglove port on a --host other than loopback (it shows the camera "
        "and the true poses; ISPACE_SERVER_FOXGLOVE_PUBLIC)",
    )
    s.set_defaults(run=run)


def ready_line(host: str, port: int, db_path: Path) -> str:
    netloc = f"[{host}]:{port}" if ":" in host else f"{host}:{port}"
    return (
        f"ispace server ready: listening on http://{netloc} (WebSockets ws://{netloc}), "
        f"run store {db_path.resolve()}"
    )


def check_foxglove_exposure(settings: ServerSettings) -> None:
    """The Foxglove port shows the camera and the true poses: on a host reachable from
    other machines, only when asked for (before anything starts: one line)."""
    from server.viz.gate import is_loopback

    exposed = settings.foxglove_port is not None and not is_loopback(settings.host)
    if exposed and not settings.foxglove_public:
        raise InvalidParameter(
            f"--foxglove-port on --host {settings.host} would show the camera and the "
            "true poses to the network: add --foxglove-public "
            "(ISPACE_SERVER_FOXGLOVE_PUBLIC=true) to allow it, or keep --host on "
            "loopback and reach it through a tunnel"
        )


def log_to_stderr() -> None:
    """Our own loggers (``ispace.*``: peers connected, left or refused, runs closed) at
    INFO on stderr, one line each; other libraries' at WARNING, as before. stdout keeps
    the one ready line."""
    logging.basicConfig(level=logging.WARNING, format="%(asctime)s server %(message)s")
    logging.getLogger("ispace").setLevel(logging.INFO)


def run(args: argparse.Namespace) -> int:
    import uvicorn
    from pydantic import ValidationError

    from server.app import create_app
    from server.settings import load_settings
    from server.store import RunStore
    from server.ws_protocol import BoundedWebSocketProtocol
    from shared.startup import freeze_startup_heap, given, invalid_settings
    from shared.wire import MAX_FRAME_BYTES

    try:
        options = given(
            args,
            host="host",
            port="port",
            db_path="db",
            foxglove_port="foxglove_port",
            foxglove_origins="foxglove_origin",
            foxglove_public="foxglove_public",
        )
        settings = load_settings(**options)
    except ValidationError as err:
        raise invalid_settings(err) from None
    if not settings.token:
        raise InvalidParameter("set ISPACE_TOKEN: the server refuses to run without a token")
    check_foxglove_exposure(settings)
    RunStore(settings.db_path).close()  # an unusable store is one clear line, here
    log_to_stderr()

    class ReadyServer(uvicorn.Server):
        """uvicorn's server, which says so once it listens."""

        async def startup(self, sockets: Any = None) -> None:
            await super().startup(sockets)
            if self.started:
                bound = self.servers[0].sockets[0].getsockname() if self.servers else None
                host, port = (bound[0], bound[1]) if bound else (settings.host, settings.port)
                print(ready_line(str(host), int(port), settings.db_path), flush=True)

    config = uvicorn.Config(
        create_app(settings),
        host=settings.host,
        port=settings.port,
        ws_max_size=MAX_FRAME_BYTES + 64,
        log_level="warning",
        ws=BoundedWebSocketProtocol,
    )
    server = ReadyServer(config)
    freeze_startup_heap()
    server.run()
    if not server.started:
        print("ispace server: error: the server did not start (see above)", file=sys.stderr)
        return STARTUP_FAILURE
    return 0
