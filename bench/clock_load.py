"""The clock sync under heavy CPU load: the patrol run with CPU burners beside it.

    python -m bench.clock_load [--burners 2] [--runs 1] [--timeout 150]
        [--burn-from server|camera|goal] [--cold] [--stutter RUN,STOP
        [--stutter-what server|camera]] [--camera-offset S]

Starts the server, the UGV and the camera as processes on loopback, as ``ispace demo
--scene patrol`` does, with CPU burners (``tests/tools/burn.py``, each as busy as a
core) started before the camera connects (``--burn-from``); drives the patrol scene's
UGV to its goal, and watches the status four times a second. Every process runs on
this host's clock, so the true offset of the camera's clock and of the UGV's is 0 (the
camera's plus ``--camera-offset``): each estimate's error is read straight off the
server's (the camera's from ``ispace_camera_clock_offset_seconds``, the UGV's from the
status' ``ugv_clock_offset_s``). It prints, per run:

* the run's end, its time and the mean estimate error (estimate at capture against the
  truth at apply, as ``ispace demo`` prints it);
* how often the state became ``ugv_lost``, and the frames the server processed a
  second (the frame watchdog calls a UGV lost after 0.5 s without one);
* frames refused (``ispace_bad_frames_total``: here, frames taken to be captured in the
  server's future), and how often the camera was dropped and connected again;
* the worst error of each clock offset estimate once it had one, and its median;
* what the status said when the UGV was lost.

``--cold`` gives the processes an empty numba cache, as in a fresh clone (they compile
on first use, under the load). ``--stutter`` stops a process (SIGSTOP) for STOP s
after each RUN s: a machine so loaded that it is not scheduled for long stretches.
"""

from __future__ import annotations

import argparse
import signal
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import cv2
import httpx

from camera_sim.camera import Camera
from camera_sim.scenes import SCENARIO_DIR
from experiments.launcher import completed_run, wait_for
from experiments.rig import REPO, System
from server.nav_states import ACTIVE_STATES

POLL_S = 0.25
ACTIVE = {state.value for state in ACTIVE_STATES}


@dataclass
class Watch:
    """What the poller saw of one run."""

    states: list[str] = field(default_factory=list)
    camera_offsets: list[float] = field(default_factory=list)
    ugv_offsets: list[float] = field(default_factory=list)
    unanswered: int = 0  # status reads that timed out (10 s)
    lost_why: list[str] = field(default_factory=list)  # the status' error, when lost

    @property
    def lost(self) -> int:
        """Entries into ``ugv_lost`` (a state held over several polls counts once)."""
        return sum(
            1
            for a, b in zip(["", *self.states], self.states, strict=False)
            if b == "ugv_lost" and a != b
        )


class Stutter(threading.Thread):
    """Stops a process for ``stop_s`` after each ``run_s`` it runs (SIGSTOP, SIGCONT):
    a machine so loaded that the server is not scheduled for long stretches, as a
    container's CPU quota or a low-priority thread holding the GIL can do. Whatever is
    sent to it meanwhile waits, clock-sync replies included."""

    def __init__(self, proc: subprocess.Popen[bytes], run_s: float, stop_s: float) -> None:
        super().__init__(daemon=True)
        self.proc, self.run_s, self.stop_s = proc, run_s, stop_s
        self.done = threading.Event()

    def run(self) -> None:
        while not self.done.wait(self.run_s):
            self.proc.send_signal(signal.SIGSTOP)
            self.done.wait(self.stop_s)
            self.proc.send_signal(signal.SIGCONT)

    def end(self) -> None:
        self.done.set()
        self.join()
        self.proc.send_signal(signal.SIGCONT)


def burners(n: int, seconds: float) -> subprocess.Popen[bytes] | None:
    if n <= 0:
        return None
    return subprocess.Popen(
        [sys.executable, "-m", "tests.tools.burn", "--seconds", str(seconds), "--procs", str(n)],
        cwd=REPO,
        stderr=subprocess.DEVNULL,
    )


def metric_or_none(system: System, name: str) -> float | None:
    try:
        return system.metric(name)
    except KeyError:
        return None


def one_run(
    n_burners: int,
    timeout_s: float,
    camera_offset_s: float,
    burn_from: str,
    cold: bool,
    stutter: tuple[float, float] | None,
    stutter_what: str = "server",
) -> dict[str, Any]:
    burn = None
    stutters: Stutter | None = None
    try:
        with tempfile.TemporaryDirectory() as tmp:
            system = System(Path(tmp), scenario=SCENARIO_DIR / "patrol.json")
            if cold:
                # As in a fresh clone: numba compiles on first use, in the processes.
                system.env["NUMBA_CACHE_DIR"] = str(Path(tmp) / "numba")
            try:
                if burn_from == "server":
                    burn = burners(n_burners, timeout_s + 300.0)
                # The server's start under load can take minutes: waited for here.
                server = system.spawn("server", "server", "--port", str(system.port))
                wait_for(lambda: system.http.get("/healthz").status_code == 200, 300, "server")
                system.start_ugv()
                if burn_from == "camera":
                    burn = burners(n_burners, timeout_s + 300.0)
                if stutter is not None and stutter_what == "server":
                    stutters = Stutter(server, *stutter)
                    stutters.start()
                system.start_camera(clock_offset_s=camera_offset_s)
                if stutter is not None and stutter_what == "camera":
                    stutters = Stutter(system.procs["camera"], *stutter)
                    stutters.start()
                system.wait_seen()
                _, png = cv2.imencode(".png", Camera(system.scene).empty_frame())
                system.http.put(
                    "/api/workspace",
                    content=png.tobytes(),
                    headers={**system.auth, "Content-Type": "image/png"},
                    timeout=300,
                ).raise_for_status()
                if burn_from == "goal":
                    burn = burners(n_burners, timeout_s + 300.0)
                # The goal's planning takes seconds on a loaded machine.
                x, y = system.scene.goal_xy
                r = system.http.post(
                    "/api/ugvs/ugv1/goal", json={"x": x, "y": y}, headers=system.auth, timeout=120
                )
                r.raise_for_status()
                run_id = r.json()["run_id"]
                watch = Watch()
                frames0 = metric_or_none(system, "ispace_frames_total") or 0.0
                t0 = time.monotonic()
                while time.monotonic() - t0 < timeout_s:
                    try:
                        status = system.status()
                    except httpx.TimeoutException:
                        watch.unanswered += 1
                        continue
                    if status["state"] == "ugv_lost" and watch.states[-1:] != ["ugv_lost"]:
                        watch.lost_why.append(str(status["error"]))
                    watch.states.append(status["state"])
                    if status["ugv_clock_offset_s"] is not None:
                        watch.ugv_offsets.append(status["ugv_clock_offset_s"])
                    try:
                        camera = metric_or_none(system, "ispace_camera_clock_offset_seconds")
                    except httpx.TimeoutException:
                        camera = None
                    if camera is not None:
                        watch.camera_offsets.append(camera - camera_offset_s)
                    if status["state"] not in ACTIVE:
                        break
                    time.sleep(POLL_S)
                elapsed = time.monotonic() - t0
                run = wait_for(
                    lambda: completed_run(system.http, run_id, headers=system.auth), 10, "run"
                )
                bad = metric_or_none(system, "ispace_bad_frames_total") or 0.0
                frames = (metric_or_none(system, "ispace_frames_total") or 0.0) - frames0
                camera_log = (Path(tmp) / "camera.log").read_text(errors="replace")
            finally:
                if stutters is not None:
                    stutters.end()
                system.close()
    finally:
        if burn is not None:
            burn.terminate()
            burn.wait(timeout=10)
    samples = [s for s in run["samples"] if s["true_x"] is not None and s["est_x"] is not None]
    errors = [
        ((s["est_x"] - s["true_x"]) ** 2 + (s["est_y"] - s["true_y"]) ** 2) ** 0.5 for s in samples
    ]
    return {
        "end": run.get("end_state") or watch.states[-1],
        "time_s": elapsed,
        "est_err_mean_cm": 100 * statistics.fmean(errors) if errors else None,
        "lost": watch.lost,
        "bad_frames": int(bad),
        "frames_per_s": frames / elapsed,
        "camera_reconnects": max(0, camera_log.count("streaming to") - 1),
        "future_logged": camera_log.count("in the server's future"),
        "camera_offset_worst_ms": _worst_ms(watch.camera_offsets),
        "camera_offset_median_ms": _median_ms(watch.camera_offsets),
        "ugv_offset_worst_ms": _worst_ms(watch.ugv_offsets),
        "ugv_offset_median_ms": _median_ms(watch.ugv_offsets),
        "unanswered": watch.unanswered,
        "lost_why": sorted(set(watch.lost_why)),
    }


def _worst_ms(errors: list[float]) -> float | None:
    return 1e3 * max(errors, key=abs) if errors else None


def _median_ms(errors: list[float]) -> float | None:
    return 1e3 * statistics.median(errors) if errors else None


def _cell(value: Any) -> str:
    if value is None:
        return "-"
    return f"{value:.1f}" if isinstance(value, float) else str(value)


COLUMNS = (
    ("end", "end"),
    ("time_s", "time (s)"),
    ("est_err_mean_cm", "estimate error, mean (cm)"),
    ("lost", "ugv_lost"),
    ("frames_per_s", "frames processed a second"),
    ("bad_frames", "frames refused"),
    ("camera_reconnects", "camera dropped"),
    ("camera_offset_median_ms", "camera offset error, median (ms)"),
    ("camera_offset_worst_ms", "camera offset error, worst (ms)"),
    ("ugv_offset_median_ms", "UGV offset error, median (ms)"),
    ("ugv_offset_worst_ms", "UGV offset error, worst (ms)"),
    ("unanswered", "status reads timed out"),
)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python -m bench.clock_load", description=__doc__)
    p.add_argument("--burners", type=int, default=2, help="CPU burner processes (default 2)")
    p.add_argument("--runs", type=int, default=1, help="runs, one after the other (default 1)")
    p.add_argument("--timeout", type=float, default=150.0, help="give a run up after, s")
    p.add_argument(
        "--camera-offset", type=float, default=0.0, help="run the camera's clock this far ahead, s"
    )
    p.add_argument(
        "--burn-from",
        choices=("server", "camera", "goal"),
        default="camera",
        help="start the burners before the server, before the camera connects (its "
        "clock sync starts under load; the default) or at the goal",
    )
    p.add_argument(
        "--cold",
        action="store_true",
        help="an empty numba cache for the processes, as in a fresh clone (they compile "
        "on first use, under the load)",
    )
    p.add_argument(
        "--stutter",
        default=None,
        metavar="RUN,STOP",
        help="from before the camera connects, stop the server STOP s after each RUN s",
    )
    p.add_argument(
        "--stutter-what",
        choices=("server", "camera"),
        default="server",
        help="the process --stutter stops (default the server): a camera stopped while "
        "a clock-sync request waits for it answers it late",
    )
    args = p.parse_args(argv)
    stutter = None
    if args.stutter is not None:
        run_s, stop_s = (float(v) for v in args.stutter.split(","))
        stutter = (run_s, stop_s)
    print(
        f"patrol, {args.burners} CPU burners from the {args.burn_from}'s start, "
        f"{'a cold' if args.cold else 'the'} numba cache, "
        + (
            f"the {args.stutter_what} stopped {stutter[1]} s every {sum(stutter)} s, "
            if stutter
            else ""
        )
        + f"camera clock {args.camera_offset:+.1f} s ahead (the estimates' errors are against "
        "that and 0)\n"
    )
    print("| run | " + " | ".join(title for _, title in COLUMNS) + " |")
    print("|---:|" + "---|" * len(COLUMNS), flush=True)
    why: list[str] = []
    for k in range(args.runs):
        row = one_run(
            args.burners,
            args.timeout,
            args.camera_offset,
            args.burn_from,
            args.cold,
            stutter,
            args.stutter_what,
        )
        cells = " | ".join(_cell(row[key]) for key, _ in COLUMNS)
        print(f"| {k + 1} | {cells} |", flush=True)
        why.append(f"run {k + 1}: ugv_lost with the error {row['lost_why']}")
    print("\n" + "\n".join(why))
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
