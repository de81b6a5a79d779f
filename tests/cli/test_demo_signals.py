"""SIGTERM to ``ispace demo`` stops its server, UGV and camera: none is left orphaned.

The children are found in ``/proc`` (each process's parent is the 4th field of its
``stat``) while the demo runs, before the signal; afterwards none of them may exist.
"""

from __future__ import annotations

import os
import queue
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[2]

pytestmark = [
    pytest.mark.integration,
    pytest.mark.slow,
    pytest.mark.skipif(not Path("/proc/self/stat").exists(), reason="needs Linux /proc"),
]


def children_of(pid: int) -> dict[int, str]:
    """The live children of ``pid``: their pid and command line."""
    found = {}
    for entry in Path("/proc").iterdir():
        if not entry.name.isdigit():
            continue
        try:
            stat = (entry / "stat").read_text()
            cmdline = (entry / "cmdline").read_bytes().replace(b"\0", b" ").decode()
        except OSError:
            continue  # ended meanwhile
        # The command name (2nd field) is in parentheses and may hold spaces.
        fields = stat[stat.rindex(")") + 2 :].split()
        if int(fields[1]) == pid and fields[0] != "Z":
            found[int(entry.name)] = cmdline
    return found


def alive(pid: int, cmdline: str) -> bool:
    try:
        now = (Path("/proc") / str(pid) / "cmdline").read_bytes().replace(b"\0", b" ").decode()
    except OSError:
        return False
    return now == cmdline  # a reused pid is another process


def lines_of(proc: subprocess.Popen[str]) -> queue.Queue[str]:
    out: queue.Queue[str] = queue.Queue()

    def pump() -> None:
        assert proc.stdout is not None
        for line in proc.stdout:
            out.put(line)

    threading.Thread(target=pump, daemon=True).start()
    return out


def wait_for_line(out: queue.Queue[str], prefix: str, timeout_s: float) -> str:
    deadline = time.monotonic() + timeout_s
    seen = []
    while time.monotonic() < deadline:
        try:
            line = out.get(timeout=max(0.1, deadline - time.monotonic()))
        except queue.Empty:
            break
        seen.append(line)
        if line.startswith(prefix):
            return line
    raise AssertionError(f"no line starting {prefix!r} within {timeout_s} s; got {seen}")


@pytest.mark.parametrize("sig", [signal.SIGTERM, signal.SIGHUP])
def test_a_signal_to_the_demo_stops_its_server_ugv_and_camera(sig):
    env = {k: v for k, v in os.environ.items() if not k.startswith("ISPACE_")}
    demo = subprocess.Popen(
        [sys.executable, "-m", "ispace_cli", "demo", "--stay"],
        cwd=REPO,
        env=env,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,  # so that a failure here can kill the whole group
    )
    try:
        out = lines_of(demo)
        # Printed once the server answers; the UGV and camera were started before it.
        wait_for_line(out, "server ", 120)
        children = children_of(demo.pid)
        kinds = sorted(cmd.split(" ispace_cli ")[1].split()[0] for cmd in children.values())
        assert kinds == ["camera", "server", "ugv"], children
        demo.send_signal(sig)
        assert demo.wait(timeout=30) == 128 + sig
        left = {pid: cmd for pid, cmd in children.items() if alive(pid, cmd)}
        assert not left, f"left running after the demo ended: {left}"
    finally:
        if demo.poll() is None:
            os.killpg(demo.pid, signal.SIGKILL)
            demo.wait()
