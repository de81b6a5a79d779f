"""``ispace server`` says, in one line, where it listens, where its run store is, and
that it is ready, once uvicorn is listening (not before)."""

from __future__ import annotations

import os
import re
import subprocess
import sys
import threading
from pathlib import Path

import httpx
import pytest

REPO = Path(__file__).resolve().parents[2]
READY = re.compile(
    r"^ispace server ready: listening on http://127\.0\.0\.1:(\d+) "
    r"\(WebSockets ws://127\.0\.0\.1:\1\), run store (.+)$"
)

pytestmark = pytest.mark.integration


def test_the_server_prints_one_ready_line_once_it_listens(tmp_path):
    db = tmp_path / "store" / "runs.sqlite3"
    db.parent.mkdir()
    env = {k: v for k, v in os.environ.items() if not k.startswith("ISPACE_")}
    env["ISPACE_TOKEN"] = "t0ken"
    proc = subprocess.Popen(
        [sys.executable, "-m", "ispace_cli", "server", "--port", "0", "--db", str(db)],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    lines: list[str] = []
    reader = threading.Thread(target=lambda: lines.append(proc.stdout.readline()), daemon=True)
    try:
        reader.start()
        reader.join(timeout=90)
        assert lines and lines[0], (
            f"no ready line; stderr: {proc.stderr.read() if proc.poll() is not None else ''}"
        )
        match = READY.match(lines[0].rstrip("\n"))
        assert match, lines[0]
        assert Path(match[2]) == db.resolve()
        # Ready means listening: the port it names answers at once.
        r = httpx.get(f"http://127.0.0.1:{match[1]}/healthz", timeout=5, trust_env=False)
        assert r.status_code == 200
    finally:
        proc.terminate()
        proc.wait(timeout=15)
    assert proc.stdout.read() == ""  # the one line, and nothing more


def test_without_a_token_it_says_so_in_one_line(tmp_path):
    env = {k: v for k, v in os.environ.items() if not k.startswith("ISPACE_")}
    proc = subprocess.run(
        [sys.executable, "-m", "ispace_cli", "server", "--db", str(tmp_path / "r.sqlite3")],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stdout == ""
    assert proc.stderr.strip() == (
        "ispace server: error: set ISPACE_TOKEN: the server refuses to run without a token"
    )
