"""A UGV or camera whose token the server refuses stops with the reason (exit status 2);
a refusal that may pass (the UGV's id held by a live connection) is retried, whatever
words its reason has (a UGV whose id held "token" was taken as refused).

The server here is an in-process websockets server that refuses as the real one does
(accept, then close 4401 "a valid token is required"), as one before 4401 did (1008 and
the same reason), or as a proxy in front of it may (HTTP 401 at the handshake).
"""

from __future__ import annotations

import asyncio
import subprocess
import sys
import threading
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import pytest
from websockets.sync.server import ServerConnection, serve

from shared.errors import InvalidParameter

REPO = Path(__file__).resolve().parents[2]
REASON = "a valid token is required"


@contextmanager
def refusing_server(how: str, busy_id: str = "ugv1") -> Iterator[tuple[str, list[str]]]:
    """A server on a free port that refuses every peer ``how`` ("close": 4401, "old":
    an older server's 1008 with the token's reason, "http": 401, or "busy": 1008 with
    ``busy_id`` already connected); yields its ws:// base and the paths it was asked
    for."""
    paths: list[str] = []

    def process_request(connection: ServerConnection, request):  # type: ignore[no-untyped-def]
        paths.append(request.path)
        if how == "http":
            return connection.respond(401, "a valid bearer token is required\n")
        return None

    def handler(ws: ServerConnection) -> None:
        if how == "close":
            ws.close(code=4401, reason=REASON)
        elif how == "old":
            ws.close(code=1008, reason=REASON)
        else:
            ws.close(code=1008, reason=f"UGV {busy_id} is already connected")

    with serve(handler, "127.0.0.1", 0, process_request=process_request) as server:
        thread = threading.Thread(target=server.serve_forever, daemon=True)
        thread.start()
        port = server.socket.getsockname()[1]
        try:
            yield f"ws://127.0.0.1:{port}", paths
        finally:
            server.shutdown()
            thread.join(timeout=5)


def run_ugv(base: str, timeout_s: float, ugv_id: str = "ugv1") -> None:
    from ugv_client.process import SimulatedUGV, UGVSettings

    settings = UGVSettings(server=base, id=ugv_id, truth_port=0, ISPACE_TOKEN="wrong")
    asyncio.run(asyncio.wait_for(SimulatedUGV(settings).run(), timeout_s))


def run_camera(base: str, timeout_s: float) -> None:
    from camera_sim.process import CameraProcess, CameraSettings

    # No UGV truth to follow: the camera still connects to the server, and is refused.
    settings = CameraSettings(server=base, ugv_truth="ws://127.0.0.1:9", ISPACE_TOKEN="wrong")
    asyncio.run(asyncio.wait_for(CameraProcess(settings).run(), timeout_s))


RUNNERS = {"ugv": run_ugv, "camera": run_camera}


@pytest.mark.parametrize("how", ["close", "old", "http"])
@pytest.mark.parametrize("peer", ["ugv", "camera"])
def test_a_refused_token_ends_the_process_with_the_reason(peer, how):
    with refusing_server(how) as (base, paths), pytest.raises(InvalidParameter) as refused:
        RUNNERS[peer](base, timeout_s=20)
    message = str(refused.value)
    assert "refused" in message and "ISPACE_TOKEN" in message and base in message
    assert ("401" if how == "http" else "valid token") in message
    assert len(paths) == 1  # not retried


@pytest.mark.parametrize("ugv_id", ["ugv1", "token1", "my-token"])
def test_a_ugv_whose_id_is_busy_retries(ugv_id):
    with refusing_server("busy", ugv_id) as (base, paths), pytest.raises(TimeoutError):
        run_ugv(base, timeout_s=3, ugv_id=ugv_id)
    assert len(paths) >= 2


@pytest.mark.parametrize("peer", ["ugv", "camera"])
def test_the_command_exits_2_with_one_line(peer):
    with refusing_server("close") as (base, _):
        args = ["--truth-port", "0"] if peer == "ugv" else ["--ugv-truth", "ws://127.0.0.1:9"]
        proc = subprocess.run(
            [sys.executable, "-m", "ispace_cli", peer, "--server", base, *args],
            cwd=REPO,
            env={"PATH": "/usr/bin:/bin", "ISPACE_TOKEN": "wrong"},
            capture_output=True,
            text=True,
            timeout=60,
        )
    assert proc.returncode == 2, proc.stderr
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith(f"ispace {peer}: error: the server at {base}") and REASON in last
    assert "Traceback" not in proc.stderr
