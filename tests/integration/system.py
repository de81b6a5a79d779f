"""Real processes for integration tests: free ports, readiness waits, certain cleanup."""

from __future__ import annotations

import contextlib
import json
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import time
from pathlib import Path

import cv2
import httpx
from websockets.sync.client import connect

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name, scene_from_scenario
from experiments.launcher import netem_args
from shared.scenario import load_scenario

REPO = Path(__file__).resolve().parents[2]


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


def wait_until(check, timeout: float = 30.0, what: str = "condition", interval: float = 0.05):
    deadline = time.monotonic() + timeout
    last = None
    while time.monotonic() < deadline:
        try:
            value = check()
            if value:
                return value
        except (httpx.HTTPError, OSError, KeyError, ValueError) as exc:
            last = exc
        time.sleep(interval)
    raise AssertionError(f"timed out waiting for {what} (last error: {last})")


class System:
    """Server, UGV and camera as real processes on loopback."""

    def __init__(
        self,
        tmp: Path,
        scene: str = "several-boxes",
        start: tuple | None = None,
        scenario: Path | None = None,
    ):
        self.tmp = tmp
        self.scenario = scenario
        self.scene = (
            scene_from_scenario(load_scenario(scenario)) if scenario else scene_by_name(scene)
        )
        self.epoch: float | None = None  # the scenario's t = 0, once the camera runs
        self.token = secrets.token_urlsafe(16)
        self.port, self.truth_port = free_port(), free_port()
        self.db = tmp / "runs.sqlite3"
        self.env = {
            **os.environ,
            "ISPACE_TOKEN": self.token,
            "ISPACE_SERVER_DB_PATH": str(self.db),
            "PYTHONPATH": str(REPO),
        }
        self.start_pose = start or self.scene.start
        self.procs: dict[str, subprocess.Popen] = {}
        self.http = httpx.Client(
            base_url=f"http://127.0.0.1:{self.port}", timeout=10, trust_env=False
        )

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def spawn(self, name: str, *args: str, env: dict | None = None) -> subprocess.Popen:
        log = (self.tmp / f"{name}.log").open("ab")
        proc = subprocess.Popen(
            [sys.executable, "-m", "ispace_cli", *args],
            cwd=REPO,
            env=env or self.env,
            stdout=log,
            stderr=subprocess.STDOUT,
        )
        self.procs[name] = proc
        return proc

    def start_server(self, **settings: str) -> None:
        """``settings``: ``ServerSettings`` fields, as ``ISPACE_SERVER_<NAME>``."""
        env = {**self.env, **{f"ISPACE_SERVER_{k.upper()}": v for k, v in settings.items()}}
        self.spawn("server", "server", "--port", str(self.port), env=env)
        wait_until(lambda: self.http.get("/healthz").status_code == 200, 60, "the server")

    def start_proxy(self, name: str, delay_s: float, jitter_s: float = 0.0) -> tuple[str, str]:
        """A netem proxy in front of the server; (WebSocket base, control URL)."""
        listen, control = free_port(), free_port()
        self.spawn(name, *netem_args(self.port, listen, control, delay_s, jitter_s))
        url = f"http://127.0.0.1:{control}/"
        wait_until(lambda: self.http.get(url).status_code == 200, 30, f"the {name} proxy")
        return f"ws://127.0.0.1:{listen}", url

    def start_ugv(
        self, token: str | None = None, server: str | None = None, **settings: str
    ) -> None:
        """The UGV; ``settings`` are its ISPACE_UGV_* settings, by lower-case name."""
        x, y, theta = self.start_pose
        env = dict(self.env, **{f"ISPACE_UGV_{k.upper()}": v for k, v in settings.items()})
        if token is not None:
            env["ISPACE_TOKEN"] = token
        self.spawn(
            "ugv",
            "ugv",
            "--server",
            server or self.ws,
            "--id",
            "ugv1",
            "--truth-port",
            str(self.truth_port),
            "--start",
            f"{x},{y},{math.degrees(theta)}",
            env=env,
        )
        wait_until(lambda: self.truth() is not None, 60, "the UGV's truth endpoint")

    def start_camera(self, server: str | None = None, clock_offset_s: float = 0.0) -> None:
        if self.scenario is not None:
            self.epoch = time.time()
            what = ["--scenario", str(self.scenario), "--scenario-epoch", repr(self.epoch)]
        else:
            what = ["--scene", self.scene.name]
        self.spawn(
            "camera",
            "camera",
            "--server",
            server or self.ws,
            "--ugv-truth",
            f"ws://127.0.0.1:{self.truth_port}",
            *what,
            "--clock-offset",
            str(clock_offset_s),
        )

    def start_all(self) -> None:
        self.start_server()
        self.start_ugv()
        self.start_camera()
        self.wait_seen()

    def wait_seen(self) -> None:
        def seen():
            r = self.http.get("/api/ugvs/ugv1", headers=self.auth)
            return r.status_code == 200 and r.json()["connected"] and r.json()["pose"]

        wait_until(seen, 60, "the server to see and reach the UGV")

    def upload(self, scene=None) -> httpx.Response:
        _, png = cv2.imencode(".png", Camera(scene or self.scene).empty_frame())
        return self.http.put(
            "/api/workspace",
            content=png.tobytes(),
            headers={**self.auth, "Content-Type": "image/png"},
        )

    def set_goal(self, xy: tuple[float, float] | None = None) -> dict:
        x, y = xy or self.scene.goal_xy
        r = self.http.post("/api/ugvs/ugv1/goal", json={"x": x, "y": y}, headers=self.auth)
        assert r.status_code == 202, r.text
        return r.json()

    def metric(self, name: str) -> float:
        """One value from the server's Prometheus /metrics: ``name`` may carry labels,
        as in ``ispace_peers_closed_total{peer="ugv",reason="too_slow"}``."""
        for line in self.http.get("/metrics", headers=self.auth).text.splitlines():
            if line.startswith(name + " "):
                return float(line.split()[1])
        raise KeyError(name)

    def status(self) -> dict:
        return self.http.get("/api/ugvs/ugv1", headers=self.auth).json()

    def truth(self) -> dict | None:
        """The UGV's true pose and twist, read from its own endpoint."""
        with connect(f"ws://127.0.0.1:{self.truth_port}", open_timeout=2, proxy=None) as ws:
            return json.loads(ws.recv(timeout=2))

    def kill(self, name: str) -> None:
        proc = self.procs.pop(name)
        proc.send_signal(signal.SIGKILL)
        proc.wait(timeout=10)

    def close(self) -> None:
        self.http.close()
        for proc in self.procs.values():
            if proc.poll() is None:
                proc.terminate()
        for proc in self.procs.values():
            with contextlib.suppress(subprocess.TimeoutExpired):
                proc.wait(timeout=5)
            if proc.poll() is None:
                proc.kill()
                proc.wait()
