"""What faults cost the real networked system on loopback, each beside its baseline.

    python -m bench.faults [--only stall|bomb|kill]

* stall: the run's time to the goal with a peer that never reads beside the UGV (a
  4 KB receive buffer, ~4 kB error replies drawn at 90 a second, as in the hostile
  review), against the same run without it. Target: the same time, within noise.
* bomb: the server's peak memory after a 632-byte JPEG that declares 20000 x 20000 px
  is uploaded, against its peak before. Target: no growth.
* kill: the UGV's speed 0.5 s after the server is killed (``kill -9``), from the UGV's
  own pose stream, against its speed at the kill; and the interrupted run's end state
  once the server is back on the same store. Target: standing still, ``interrupted``.

Each scenario starts its own server, UGV and camera processes.
"""

from __future__ import annotations

import argparse
import json
import struct
import tempfile
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
from websockets.sync.client import connect

from experiments.launcher import wait_for
from experiments.rig import StalledPeer, System


def peak_rss_mb(pid: int) -> float:
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmHWM"):
            return int(line.split()[1]) / 1024
    raise RuntimeError("no VmHWM in /proc: not Linux?")


def jpeg_bomb() -> bytes:
    ok, enc = cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))
    assert ok
    data = bytearray(enc.tobytes())
    i = data.find(b"\xff\xc0")
    data[i + 5 : i + 9] = struct.pack("!HH", 20000, 20000)
    data[i:i] = b"\xff"  # a legal fill byte before the SOF
    return bytes(data)


def started(tmp: Path) -> System:
    system = System(tmp)
    system.start_all()
    assert system.upload().status_code == 200
    return system


def time_to_goal(system: System) -> float:
    system.set_goal()
    t0 = time.monotonic()
    wait_for(lambda: system.status()["state"] == "arrived", 90, "the arrival", 0.1)
    return time.monotonic() - t0


def stall(tmp: Path) -> dict[str, Any]:
    times = {}
    for stalled in (False, True):
        (tmp / str(stalled)).mkdir()
        system = started(tmp / str(stalled))
        peers = []
        try:
            if stalled:
                peers = [
                    StalledPeer(f"{system.ws}/ws/ugv/stall?marker=3", system.token, rate=180.0),
                    StalledPeer(f"{system.ws}/ws/telemetry", system.token, rate=0.0),
                ]
            times[stalled] = time_to_goal(system)
        finally:
            for peer in peers:
                peer.close()
            system.close()
    return {
        "with_stalled_peer_s": round(times[True], 2),
        "baseline_without_s": round(times[False], 2),
        "ratio": round(times[True] / times[False], 3),
    }


def bomb(tmp: Path) -> dict[str, Any]:
    system = started(tmp)
    try:
        pid = system.procs["server"].pid
        before = peak_rss_mb(pid)
        t0 = time.perf_counter()
        r = system.http.put(
            "/api/workspace",
            content=jpeg_bomb(),
            headers={**system.auth, "Content-Type": "image/jpeg"},
            timeout=60,
        )
        refused_s = time.perf_counter() - t0
        after = peak_rss_mb(pid)
    finally:
        system.close()
    return {
        "status": r.status_code,
        "refused_in_s": round(refused_s, 3),
        "peak_rss_after_mb": round(after, 1),
        "baseline_peak_before_mb": round(before, 1),
        "ratio": round(after / before, 3),
    }


def kill(tmp: Path) -> dict[str, Any]:
    system = started(tmp)
    try:
        run_id = system.set_goal()["run_id"]
        wait_for(lambda: abs(system.truth()["linear_x"]) > 0.1, 30, "the UGV to move")
        time.sleep(1.0)
        url = f"ws://127.0.0.1:{system.truth_port}"
        with connect(url, open_timeout=2, proxy=None) as truth:
            at_kill = abs(json.loads(truth.recv(timeout=2))["linear_x"])
            system.kill("server")
            t_kill = time.time()
            while True:
                pose = json.loads(truth.recv(timeout=2))
                if pose["t"] >= t_kill + 0.5:
                    after = abs(pose["linear_x"])
                    break
        system.start_server()
        run = system.http.get(f"/api/runs/{run_id}", headers=system.auth).json()
    finally:
        system.close()
    return {
        "speed_0_5_s_after_kill_mps": round(after, 4),
        "baseline_speed_at_kill_mps": round(at_kill, 4),
        "ratio": round(after / at_kill, 4) if at_kill else None,
        "interrupted_run_end_state": run.get("end_state"),
    }


SCENARIOS = {"stall": stall, "bomb": bomb, "kill": kill}


def main() -> None:
    p = argparse.ArgumentParser(description=__doc__)
    p.add_argument("--only", choices=sorted(SCENARIOS), action="append")
    args = p.parse_args()
    for name in args.only or list(SCENARIOS):
        with tempfile.TemporaryDirectory() as tmp:
            print(name, json.dumps(SCENARIOS[name](Path(tmp))), flush=True)


if __name__ == "__main__":
    main()
