"""The stored loop delay against the true one, for one-way and symmetric delays.

    python -m bench.loop_delay_bias [--rows all|quick] [--seconds 12]

Each row is one run of the real processes (server, UGV, camera on loopback) with a
netem proxy on each link whose two directions are set apart: commands (server to UGV),
acknowledgements (UGV to server), frames (camera to server) and the clock-sync
requests (server to camera). The UGV drives to the default scene's goal, and every
control step of the run is read back from the store.

* **stored**: each sample's ``loop_delay_s``, the frame's capture to the command
  applied, with both ends put on the server's clock by the estimates of the camera's
  and the UGV's clock offsets (``shared/clock.py``).
* **truth**: the same interval on the one clock the camera and the UGV really share
  (this host's): the stored figure plus the UGV's offset estimate, less the camera's.
  Both true offsets are 0 here, so each estimate is its own error; they are read four
  times a second during the run (the status' ``ugv_clock_offset_s`` and
  ``ispace_camera_clock_offset_seconds``), and their medians used.
* **predicted error**: what no two-way exchange can see, half of each link's
  asymmetry: ``-(commands - acks) / 2 - (frames - sync requests) / 2``. A command link
  slower towards the UGV makes the UGV's clock look ahead, and so the command applied
  sooner; a camera link slower towards the server makes the camera's clock look
  behind, and so the frame captured later.

Beside them, what the dashboard showed: the status' ``loop_delay_s`` polled four times
a second during the run (its median, how many distinct values it took, and how many
polls found it null).

The figures are medians over the run's samples. A symmetric link gives no error; all
of a delay on one direction shows half of it as error.
"""

from __future__ import annotations

import argparse
import statistics
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import httpx

from experiments.launcher import completed_run, free_port, wait_for
from experiments.rig import System
from server.nav_states import ACTIVE_STATES

POLL_S = 0.25
ACTIVE = {state.value for state in ACTIVE_STATES}


@dataclass(frozen=True)
class Case:
    """Added one-way delays (s) of one run."""

    name: str
    commands: float = 0.0  # server -> UGV
    acks: float = 0.0  # UGV -> server
    frames: float = 0.0  # camera -> server
    syncs: float = 0.0  # server -> camera (the clock-sync requests)

    @property
    def predicted_error_s(self) -> float:
        return -(self.commands - self.acks) / 2 - (self.frames - self.syncs) / 2


CASES = (
    Case("no added delay"),
    Case("commands 0.1 s, one way", commands=0.1),
    Case("commands 0.3 s, one way", commands=0.3),
    Case("frames 0.1 s, one way", frames=0.1),
    Case("frames 0.3 s, one way", frames=0.3),
    Case("command link 0.3 s each way", commands=0.3, acks=0.3),
    Case("camera link 0.3 s each way", frames=0.3, syncs=0.3),
    Case("both links 0.15 s each way", commands=0.15, acks=0.15, frames=0.15, syncs=0.15),
    Case("commands 0.3 s and frames 0.3 s, one way", commands=0.3, frames=0.3),
)
QUICK = ("no added delay", "commands 0.3 s, one way", "frames 0.3 s, one way")


def proxy(system: System, name: str, client_to_server_s: float, server_to_client_s: float) -> str:
    """A netem proxy in front of the server, each direction set on its own; its URL."""
    listen, control = free_port(), free_port()
    system.spawn(
        name,
        "netem",
        "--upstream",
        f"127.0.0.1:{system.port}",
        "--listen",
        f"127.0.0.1:{listen}",
        "--control",
        f"127.0.0.1:{control}",
        "--delay",
        f"{1e3 * client_to_server_s:.3f}ms",
        "--reverse-delay",
        f"{1e3 * server_to_client_s:.3f}ms",
    )
    url = f"http://127.0.0.1:{control}/"
    wait_for(lambda: system.http.get(url).status_code == 200, 60, f"the {name} proxy")
    return f"ws://127.0.0.1:{listen}"


def one_run(case: Case, seconds: float) -> dict[str, Any]:
    with tempfile.TemporaryDirectory() as tmp:
        system = System(Path(tmp))
        try:
            system.spawn("server", "server", "--port", str(system.port))
            wait_for(lambda: system.http.get("/healthz").status_code == 200, 300, "server")
            system.start_ugv(server=proxy(system, "netem-ugv", case.acks, case.commands))
            system.start_camera(server=proxy(system, "netem-camera", case.frames, case.syncs))
            system.wait_seen()
            system.http.put(
                "/api/workspace",
                content=_empty_png(system),
                headers={**system.auth, "Content-Type": "image/png"},
                timeout=300,
            ).raise_for_status()
            # As the harness starts: the UGV acts on commands (its clock is synced), and
            # both clocks have had a few exchanges, before the goal.
            wait_for(lambda: system.status()["synced"], 60, "the UGV's clock sync")
            time.sleep(3.0)
            x, y = system.scene.goal_xy
            r = system.http.post(
                "/api/ugvs/ugv1/goal", json={"x": x, "y": y}, headers=system.auth, timeout=120
            )
            r.raise_for_status()
            run_id = r.json()["run_id"]
            ugv, camera = [], []
            shown: list[float | None] = []  # the status' loop_delay_s, as the dashboard
            t0 = time.monotonic()
            while time.monotonic() - t0 < seconds:
                try:
                    status = system.status()
                    offset = system.metric("ispace_camera_clock_offset_seconds")
                except (httpx.TimeoutException, KeyError):
                    continue
                if status["ugv_clock_offset_s"] is not None:
                    ugv.append(status["ugv_clock_offset_s"])
                shown.append(status["loop_delay_s"])
                camera.append(offset)
                if status["state"] not in ACTIVE:
                    break
                time.sleep(POLL_S)
            system.http.delete("/api/ugvs/ugv1/goal", headers=system.auth, timeout=30)
            run = completed_run(system.http, run_id, timeout_s=10, headers=system.auth)
        finally:
            system.close()
    stored = [s["loop_delay_s"] for s in run["samples"] if s["loop_delay_s"] is not None]
    u, c = statistics.median(ugv), statistics.median(camera)
    truth = [d + u - c for d in stored]
    return {
        "samples": len(stored),
        "truth": statistics.median(truth),
        "stored": statistics.median(stored),
        "error": statistics.median(s - t for s, t in zip(stored, truth, strict=True)),
        "ugv_offset": u,
        "camera_offset": c,
        "offset_spread": max(max(ugv) - min(ugv), max(camera) - min(camera)),
        "shown": [v for v in shown if v is not None],
        "shown_null": sum(v is None for v in shown),
        "shown_polls": len(shown),
    }


def _shown(row: dict[str, Any]) -> str:
    """What the dashboard showed: the median, how many values it took, and the polls
    that found it null (each poll's value, so a figure stuck at an old value shows as
    few distinct values)."""
    shown = row["shown"]
    median = f"{statistics.median(shown):.3f}" if shown else "-"
    return f"{median}, {len(set(shown))}, {row['shown_null']}/{row['shown_polls']}"


def _empty_png(system: System) -> bytes:
    import cv2

    from camera_sim.camera import Camera

    ok, png = cv2.imencode(".png", Camera(system.scene).empty_frame())
    assert ok
    return bytes(png.tobytes())


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.loop_delay_bias", description=__doc__)
    p.add_argument("--rows", choices=("all", "quick"), default="all", help="all cases, or 3")
    p.add_argument("--seconds", type=float, default=12.0, help="of driving per run")
    args = p.parse_args(argv)
    cases = CASES if args.rows == "all" else [c for c in CASES if c.name in QUICK]
    print(
        "| added one-way delays | commands / acks / frames / syncs (s) | samples "
        "| true loop delay (s) | stored (s) | error (s) | predicted error (s) "
        "| offset estimates, UGV / camera (ms) | status loop_delay_s: median (s), distinct, "
        "null polls |"
    )
    print("|---|---|---:|---:|---:|---:|---:|---|---|", flush=True)
    for case in cases:
        row = one_run(case, args.seconds)
        print(
            f"| {case.name} | {case.commands:.2f} / {case.acks:.2f} / {case.frames:.2f} / "
            f"{case.syncs:.2f} | {row['samples']} | {row['truth']:.3f} | {row['stored']:.3f} "
            f"| {row['error']:+.3f} | {case.predicted_error_s:+.3f} "
            f"| {1e3 * row['ugv_offset']:+.1f} / {1e3 * row['camera_offset']:+.1f} "
            f"| {_shown(row)} |",
            flush=True,
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
