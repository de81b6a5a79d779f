"""How the real processes end, against a real server: a camera whose token is refused
says so in one line (it printed a traceback first, 3 times in 3), Ctrl-C on a connected
UGV prints no traceback, and a UGV whose id is only busy keeps retrying even when the
id holds the word "token" (it exited 2 as "token refused").
"""

from __future__ import annotations

import signal
import subprocess
import sys
from pathlib import Path

import pytest

from experiments.launcher import free_port, wait_for
from experiments.rig import REPO, System

pytestmark = [pytest.mark.integration, pytest.mark.slow]


def ispace(*args: str) -> list[str]:
    return [sys.executable, "-m", "ispace_cli", *args]


def test_a_camera_whose_token_is_refused_prints_one_line_and_no_traceback(tmp_path: Path):
    system = System(tmp_path)
    try:
        system.start_server()
        system.start_ugv()  # a truth to follow: frames are in flight when the refusal comes
        for _ in range(3):
            proc = subprocess.run(
                ispace(
                    "camera",
                    "--server",
                    system.ws,
                    "--ugv-truth",
                    f"ws://127.0.0.1:{system.truth_port}",
                ),
                cwd=REPO,
                env={**system.env, "ISPACE_TOKEN": "wrong"},
                capture_output=True,
                text=True,
                timeout=60,
            )
            assert proc.returncode == 2, proc.stderr
            assert "Traceback" not in proc.stderr, proc.stderr
            assert "Task was destroyed" not in proc.stderr, proc.stderr
            last = proc.stderr.strip().splitlines()[-1]
            assert last.startswith(f"ispace camera: error: the server at {system.ws}")
            assert "refused this camera's token" in last
    finally:
        system.close()


def test_ctrl_c_on_a_connected_driving_ugv_prints_no_traceback(tmp_path: Path):
    system = System(tmp_path)
    log = tmp_path / "ugv.log"
    try:
        system.start_all()
        assert system.upload().status_code == 200
        for attempt in range(4):
            if attempt:
                log.unlink()
                system.start_ugv()
                system.wait_seen()
            system.set_goal()
            # Commands are flowing (and acknowledged) when the signal comes.
            before = system.metric("ispace_commands_total")
            wait_for(
                lambda b=before: system.metric("ispace_commands_total") > b + 3,
                30,
                "commands to the UGV",
            )
            ugv = system.procs.pop("ugv")
            ugv.send_signal(signal.SIGINT)
            assert ugv.wait(timeout=20) == 0
            text = log.read_text()
            assert "Traceback" not in text, text
            assert "Task was destroyed" not in text, text
    finally:
        system.close()


def test_a_ugv_whose_busy_id_holds_the_word_token_keeps_retrying(tmp_path: Path):
    system = System(tmp_path)
    try:
        system.start_server()
        for name in ("first", "second"):
            system.spawn(
                name,
                "ugv",
                "--server",
                system.ws,
                "--id",
                "token1",
                "--truth-port",
                str(free_port()),
            )
            if name == "first":

                def connected() -> bool:
                    r = system.http.get("/api/ugvs/token1", headers=system.auth)
                    return r.status_code == 200 and bool(r.json()["connected"])

                wait_for(connected, 60, "the first token1 to connect")
        second = system.procs["second"]
        log = tmp_path / "second.log"

        def refused_twice_or_ended() -> bool:
            text = log.read_text() if log.exists() else ""
            return text.count("the server refused us") >= 2 or second.poll() is not None

        wait_for(refused_twice_or_ended, 60, "the second token1 to be refused twice")
        assert second.poll() is None, log.read_text()  # still retrying: the id may free up
        assert "refused this UGV's token" not in log.read_text()
    finally:
        system.close()


@pytest.mark.parametrize("command", ["ugv", "camera"])
def test_a_server_that_dies_mid_handshake_is_retried_not_fatal(tmp_path: Path, command: str):
    """A server restarting accepts the connection and drops it before its handshake
    answer (InvalidMessage): the UGV exited on it once, mid-test, its truth server
    going away with it."""
    import socket
    import threading

    listener = socket.create_server(("127.0.0.1", 0))
    port = listener.getsockname()[1]
    accepted: list[int] = []

    def drop_every_handshake() -> None:
        while True:
            try:
                conn, _ = listener.accept()
            except OSError:
                return
            accepted.append(1)
            conn.recv(4096)
            conn.close()

    threading.Thread(target=drop_every_handshake, daemon=True).start()
    args = ["--server", f"ws://127.0.0.1:{port}"]
    if command == "ugv":
        args += ["--truth-port", str(free_port())]
    else:
        args += ["--ugv-truth", f"ws://127.0.0.1:{free_port()}", "--scene", "several-boxes"]
    proc = subprocess.Popen(
        ispace(command, *args),
        cwd=REPO,
        env={**System(tmp_path).env, "ISPACE_TOKEN": "t"},
        stdout=subprocess.DEVNULL,
        stderr=subprocess.PIPE,
        text=True,
    )
    try:
        wait_for(lambda: len(accepted) >= 3 or proc.poll() is not None, 60, "3 handshakes")
        assert proc.poll() is None, proc.communicate()[1][-2000:]
    finally:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=20)
        finally:
            proc.kill()
        listener.close()
