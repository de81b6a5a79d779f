"""The Foxglove port shows the camera and the true poses: on a host other than loopback
the server refuses it, in one line and before it listens, unless --foxglove-public."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]
SERVER = [sys.executable, "-m", "ispace_cli", "server"]


@pytest.mark.parametrize(
    "how",
    [
        ["--host", "0.0.0.0", "--foxglove-port", "0"],
        ["--host", "::", "--foxglove-port", "0"],
        ["--host", "192.0.2.1", "--foxglove-port", "0"],
    ],
)
def test_a_public_host_needs_foxglove_public(tmp_path: Path, how: list[str]) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ISPACE_")}
    env["ISPACE_TOKEN"] = "t0ken"
    proc = subprocess.run(
        [*SERVER, "--port", "0", *how, "--db", str(tmp_path / "r.sqlite3")],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2 and proc.stdout == "", proc.stdout + proc.stderr
    line = proc.stderr.strip()
    assert "\n" not in line and line.startswith("ispace server: error: --foxglove-port on")
    assert "--foxglove-public" in line


def test_a_bad_foxglove_origin_is_one_line(tmp_path: Path) -> None:
    env = {k: v for k, v in os.environ.items() if not k.startswith("ISPACE_")}
    env["ISPACE_TOKEN"] = "t0ken"
    proc = subprocess.run(
        [*SERVER, "--foxglove-origin", "app.foxglove.dev", "--db", str(tmp_path / "r.sqlite3")],
        cwd=REPO,
        env=env,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 2, proc.stderr
    assert "Traceback" not in proc.stderr and "foxglove_origins" in proc.stderr
