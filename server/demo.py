"""``ispace demo``: the whole system as three local processes, driven to one goal.

It starts the server, the UGV and the camera on free loopback ports with a random
token, uploads the scene's empty workspace, sets the goal, and prints the progress and
the final metrics. Its children are always stopped, also on Ctrl-C.
"""

from __future__ import annotations

import argparse
import contextlib
import itertools
import math
import os
import secrets
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Mapping
from pathlib import Path
from typing import Any

import cv2
import httpx

from camera_sim.camera import Camera
from camera_sim.scenes import DEFAULT_SCENE, SCENES, Scene, scene_by_name
from server.navigator import ACTIVE_STATES
from shared.errors import InvalidParameter, SolverFailed


def register(sub: Any) -> None:
    p = sub.add_parser("demo", help="run server, UGV and camera locally and drive to a goal")
    p.add_argument("--scene", default=DEFAULT_SCENE, help=f"one of {', '.join(SCENES)}")
    p.add_argument("--goal", default=None, help="X,Y in meters (default: the scene's)")
    p.add_argument("--timeout", type=float, default=180.0, help="give up after this, s")
    p.add_argument(
        "--delay",
        type=float,
        default=0.0,
        help="total added loop delay, s, injected by two netem proxies (half each)",
    )
    p.add_argument("--jitter", type=float, default=0.0, help="delay jitter, s (normal)")
    p.add_argument(
        "--stay",
        action="store_true",
        help="keep everything running after the run, to go on in the dashboard",
    )
    p.set_defaults(run=run_demo)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Children:
    """Child processes that are stopped however the demo ends."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(self, args: list[str], env: dict[str, str], log: Path) -> subprocess.Popen[bytes]:
        out = log.open("wb")
        proc = subprocess.Popen(
            [sys.executable, "-m", "server.cli", *args],
            env=env,
            stdout=out,
            stderr=subprocess.STDOUT,
        )
        self.procs.append(proc)
        return proc

    def stop(self) -> None:
        for proc in self.procs:
            if proc.poll() is None:
                proc.terminate()
        deadline = time.monotonic() + 5
        for proc in self.procs:
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            if proc.poll() is None:
                proc.kill()
                proc.wait()


def wait_for(check: Any, timeout: float, what: str) -> Any:
    deadline = time.monotonic() + timeout
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            value = check()
            if value:
                return value
        except (httpx.HTTPError, KeyError) as exc:
            last = exc
        time.sleep(0.1)
    raise SolverFailed(f"timed out waiting for {what}" + (f" ({last})" if last else ""))


def netem_args(
    upstream: int, listen: int, control: int, delay_s: float, jitter_s: float
) -> list[str]:
    """``ispace netem`` on loopback: ``delay_s`` and normal ``jitter_s`` each way."""
    return [
        "netem",
        "--upstream",
        f"127.0.0.1:{upstream}",
        "--listen",
        f"127.0.0.1:{listen}",
        "--control",
        f"127.0.0.1:{control}",
        "--delay",
        f"{1e3 * delay_s:.3f}ms",
        "--jitter",
        f"{1e3 * jitter_s:.3f}ms",
        "--distribution",
        "normal",
    ]


def start_proxy(
    children: Children,
    env: dict[str, str],
    log: Path,
    upstream: int,
    delay_s: float,
    jitter_s: float,
) -> str:
    """Start ``ispace netem`` in front of the server with ``delay_s`` (and ``jitter_s``)
    each way; returns the WebSocket base to connect through."""
    listen, control = free_port(), free_port()
    children.start(netem_args(upstream, listen, control, delay_s, jitter_s), env, log)
    with httpx.Client(timeout=2, trust_env=False) as http:
        wait_for(
            lambda: http.get(f"http://127.0.0.1:{control}/").status_code == 200,
            30,
            "the netem proxy",
        )
    return f"ws://127.0.0.1:{listen}"


class LocalSystem:
    """Server, UGV and camera (and a netem proxy per link when there is delay) started
    as child processes on free loopback ports with a random token; ``stop`` ends them."""

    def __init__(
        self,
        scene: Scene,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        prefix: str = "ispace-demo-",
    ) -> None:
        if delay_s < 0 or jitter_s < 0:
            raise InvalidParameter("--delay and --jitter must be >= 0")
        self.scene = scene
        self.token = secrets.token_urlsafe(24)
        self.port, truth_port = free_port(), free_port()
        self.work = Path(tempfile.mkdtemp(prefix=prefix))
        self.base = f"http://127.0.0.1:{self.port}"
        self.children = Children()
        env = {
            **os.environ,
            "ISPACE_TOKEN": self.token,
            "ISPACE_SERVER_DB_PATH": str(self.work / "runs.sqlite3"),
        }
        ws = f"ws://127.0.0.1:{self.port}"
        x, y, theta = scene.start
        try:
            self.children.start(["server", "--port", str(self.port)], env, self.work / "server.log")
            camera_ws, ugv_ws = ws, ws
            if delay_s > 0 or jitter_s > 0:
                # One proxy per network link, half the loop delay each, both directions.
                camera_ws, ugv_ws = (
                    start_proxy(
                        self.children,
                        env,
                        self.work / f"netem-{name}.log",
                        self.port,
                        delay_s / 2,
                        jitter_s / 2,
                    )
                    for name in ("camera", "ugv")
                )
            self.children.start(
                [
                    "ugv",
                    "--server",
                    ugv_ws,
                    "--id",
                    "ugv1",
                    "--truth-port",
                    str(truth_port),
                    "--start",
                    f"{x},{y},{math.degrees(theta)}",
                ],
                env,
                self.work / "ugv.log",
            )
            self.children.start(
                [
                    "camera",
                    "--server",
                    camera_ws,
                    "--ugv-truth",
                    f"ws://127.0.0.1:{truth_port}",
                    "--scene",
                    scene.name,
                ],
                env,
                self.work / "camera.log",
            )
        except BaseException:
            self.children.stop()
            raise

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def client(self) -> httpx.Client:
        # With the token: every /api route needs it, reads too.
        return httpx.Client(base_url=self.base, timeout=10, trust_env=False, headers=self.auth)

    def prepare(self, http: httpx.Client) -> dict[str, Any]:
        """Wait for the server, upload the empty workspace, wait until the UGV is seen."""
        wait_for(lambda: http.get("/healthz").status_code == 200, 30, "the server")
        _, png = cv2.imencode(".png", Camera(self.scene).frame(None))
        up = http.put(
            "/api/workspace",
            content=png.tobytes(),
            headers={**self.auth, "Content-Type": "image/png"},
        )
        up.raise_for_status()

        def seen() -> bool:
            r = http.get("/api/ugvs/ugv1")
            return r.status_code == 200 and r.json()["pose"] is not None

        wait_for(seen, 60, "the camera to see the UGV")
        summary: dict[str, Any] = up.json()
        return summary

    def stop(self) -> None:
        self.children.stop()


def run_demo(args: argparse.Namespace) -> int:
    scene = scene_by_name(args.scene)
    goal = scene.goal_xy
    if args.goal is not None:
        try:
            gx, gy = (float(v) for v in args.goal.split(","))
        except ValueError:
            raise InvalidParameter(f"--goal must be X,Y, got {args.goal!r}") from None
        goal = (gx, gy)
    system = LocalSystem(scene, args.delay, args.jitter)
    base = system.base
    try:
        with system.client() as http:
            wait_for(lambda: http.get("/healthz").status_code == 200, 30, "the server")
            print(f"dashboard  {base}/#token={system.token}")
            print(
                f"server     {base} (API docs {base}/docs, metrics {base}/metrics; "
                f"logs in {system.work})"
            )
            workspace = system.prepare(http)
            print(
                f"workspace  {scene.name}: {100 * workspace['obstacle_fraction']:.1f} % obstacles"
            )
            r = http.post(
                "/api/ugvs/ugv1/goal", json={"x": goal[0], "y": goal[1]}, headers=system.auth
            )
            if r.status_code != 202:
                print(f"goal refused ({r.status_code}): {r.json().get('detail')}", file=sys.stderr)
                return 2
            plan = r.json()
            print(
                f"goal       ({goal[0]:.2f}, {goal[1]:.2f}) m, path {plan['path_length_m']:.2f} m,"
                f" run {plan['run_id']}"
            )
            t0 = time.monotonic()
            status: dict[str, Any] = {}
            while time.monotonic() - t0 < args.timeout:
                status = http.get("/api/ugvs/ugv1").json()
                rtt = status["rtt_s"]
                dist = status["distance_to_goal_m"]
                print(
                    f"  {time.monotonic() - t0:5.1f} s  {status['state']:<11} "
                    f"to goal {dist if dist is None else f'{dist:.2f} m'}  "
                    f"rtt {'-' if rtt is None else f'{1e3 * rtt:.1f} ms'}  "
                    f"gain {status['gain']:.2f}",
                    flush=True,
                )
                if status["state"] not in ACTIVE_STATES:
                    break
                time.sleep(1.0)
            done = status.get("state") not in ACTIVE_STATES
            run = completed_run(http, plan["run_id"], timeout_s=5.0 if done else 0.0)
            report(run, time.monotonic() - t0)
            if args.stay:
                print(f"staying up: the dashboard is {base}/#token={system.token} (Ctrl-C ends)")
                with contextlib.suppress(KeyboardInterrupt):
                    while True:
                        time.sleep(1.0)
            return 0 if status.get("state") == "arrived" else 1
    finally:
        system.stop()


def completed_run(
    http: httpx.Client,
    run_id: int,
    timeout_s: float = 5.0,
    headers: Mapping[str, str] | None = None,
) -> dict[str, Any]:
    """The stored run, once the server has completed it: that waits for the
    acknowledgements of its last commands (a round trip or two after it ended)."""
    deadline = time.monotonic() + timeout_s
    while True:
        run: dict[str, Any] = http.get(f"/api/runs/{run_id}", headers=headers).json()
        if run.get("end_state") or time.monotonic() > deadline:
            return run
        time.sleep(0.1)


def report(run: dict[str, Any], elapsed: float) -> None:
    samples = [s for s in run["samples"] if s["true_x"] is not None and s["est_x"] is not None]
    errors = [math.hypot(s["est_x"] - s["true_x"], s["est_y"] - s["true_y"]) for s in samples]
    path = sum(
        math.hypot(b["true_x"] - a["true_x"], b["true_y"] - a["true_y"])
        for a, b in itertools.pairwise(samples)
    )
    rtts = sorted(s["rtt_s"] for s in run["samples"] if s["rtt_s"] is not None)
    metrics = run.get("metrics") or {}
    print(
        f"result     {run['end_state'] or 'running'} after {elapsed:.1f} s; "
        f"{len(run['samples'])} control steps stored"
    )
    if samples:
        print(
            # The estimate is of the frame's capture; the truth comes with the command's
            # acknowledgement, a loop delay later: under injected delay the gap is mostly
            # how far the UGV drove in between, not a localization error.
            f"path       {path:.2f} m driven; estimate at capture vs truth at apply: mean "
            f"{100 * sum(errors) / len(errors):.2f} cm, max {100 * max(errors):.2f} cm"
        )
    if metrics.get("err_max_cm") is not None:
        print(
            f"tracking   distance to the ideal path ({metrics['scored_on']}): mean "
            f"{metrics['err_mean_cm']:.2f} cm, max {metrics['err_max_cm']:.2f} cm"
        )
    if rtts:
        print(
            f"network    round trip p50 {1e3 * rtts[len(rtts) // 2]:.1f} ms, "
            f"max {1e3 * rtts[-1]:.1f} ms"
        )
