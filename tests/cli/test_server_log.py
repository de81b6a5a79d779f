"""``ispace server`` logs, one line each at INFO on stderr, every refused token (never
the token's value), and each UGV, camera and dashboard that connects or leaves. It
logged nothing after its ready line."""

from __future__ import annotations

import re
from pathlib import Path

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import connect

from experiments.launcher import wait_for
from experiments.rig import System

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def test_the_server_logs_refusals_connections_and_departures(tmp_path: Path):
    system = System(tmp_path)
    log = tmp_path / "server.log"
    wrong = "wr0ng-t0ken-value"
    try:
        system.start_server()
        for path in ("/ws/ugv/ugv7", "/ws/camera", f"/ws/telemetry?token={wrong}"):
            headers = {"Authorization": f"Bearer {wrong}"}
            with connect(system.ws + path, proxy=None, additional_headers=headers) as ws:
                with pytest.raises(ConnectionClosed) as refused:
                    ws.recv(timeout=5)
                assert refused.value.rcvd is not None and refused.value.rcvd.code == 4401
        for path in ("/ws/ugv/ugv7?marker=3", "/ws/camera", f"/ws/telemetry?token={system.token}"):
            with connect(system.ws + path, proxy=None, additional_headers=system.auth):
                pass

        expected = [
            r"refused a UGV from 127\.0\.0\.1:\d+: a wrong token \(ISPACE_TOKEN\)",
            r"refused a camera from 127\.0\.0\.1:\d+: a wrong token \(ISPACE_TOKEN\)",
            r"refused a dashboard from 127\.0\.0\.1:\d+: a wrong token \(ISPACE_TOKEN\)",
            r"UGV ugv7 connected from 127\.0\.0\.1:\d+ \(marker 3\)",
            r"UGV ugv7 disconnected from 127\.0\.0\.1:\d+",
            r"camera connected from 127\.0\.0\.1:\d+",
            r"camera disconnected from 127\.0\.0\.1:\d+",
            r"dashboard connected from 127\.0\.0\.1:\d+",
            r"dashboard disconnected from 127\.0\.0\.1:\d+",
        ]

        def all_logged() -> bool:
            text = log.read_text()
            return all(re.search(line, text) for line in expected)

        wait_for(all_logged, 30, "the server's log lines")
        text = log.read_text()
        for line in expected:
            assert len(re.findall(line, text)) == 1, (line, text)  # one line each
        assert wrong not in text and system.token not in text  # never a token's value
        assert "Traceback" not in text
    finally:
        system.close()
