"""Real processes on loopback, for the integration tests and the benchmarks that time
the real system: the server, a UGV and the camera as child processes on free ports,
each waited for until ready, all stopped for certain; and a hostile peer.

A shell (child processes, sockets, HTTP); :mod:`experiments.launcher` has the pieces it
shares with the ``demo`` and ``experiment --networked`` commands.
"""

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
import threading
import time
from pathlib import Path
from typing import Any

import cv2
import httpx
from websockets.client import ClientProtocol
from websockets.sync.client import connect
from websockets.uri import parse_uri

from camera_sim.camera import Camera
from camera_sim.scenes import Pose, Scene, scene_by_name, scene_from_scenario
from experiments.launcher import free_port, netem_args, wait_for
from shared.scenario import load_scenario

REPO = Path(__file__).resolve().parents[1]


class System:
    """Server, UGV and camera as real processes on loopback."""

    def __init__(
        self,
        tmp: Path,
        scene: str = "several-boxes",
        start: Pose | None = None,
        scenario: Path | None = None,
    ) -> None:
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
        self.procs: dict[str, subprocess.Popen[bytes]] = {}
        self.http = httpx.Client(
            base_url=f"http://127.0.0.1:{self.port}", timeout=10, trust_env=False
        )

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    @property
    def ws(self) -> str:
        return f"ws://127.0.0.1:{self.port}"

    def spawn(
        self, name: str, *args: str, env: dict[str, str] | None = None
    ) -> subprocess.Popen[bytes]:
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
        wait_for(lambda: self.http.get("/healthz").status_code == 200, 60, "the server")

    def start_proxy(self, name: str, delay_s: float, jitter_s: float = 0.0) -> tuple[str, str]:
        """A netem proxy in front of the server; (WebSocket base, control URL)."""
        listen, control = free_port(), free_port()
        self.spawn(name, *netem_args(self.port, listen, control, delay_s, jitter_s))
        url = f"http://127.0.0.1:{control}/"
        wait_for(lambda: self.http.get(url).status_code == 200, 30, f"the {name} proxy")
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
        wait_for(lambda: self.truth() is not None, 60, "the UGV's truth endpoint")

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
        def seen() -> bool:
            r = self.http.get("/api/ugvs/ugv1", headers=self.auth)
            return r.status_code == 200 and bool(r.json()["connected"] and r.json()["pose"])

        wait_for(seen, 60, "the server to see and reach the UGV")

    def upload(self, scene: Scene | None = None) -> httpx.Response:
        _, png = cv2.imencode(".png", Camera(scene or self.scene).empty_frame())
        return self.http.put(
            "/api/workspace",
            content=png.tobytes(),
            headers={**self.auth, "Content-Type": "image/png"},
        )

    def set_goal(self, xy: tuple[float, float] | None = None) -> dict[str, Any]:
        x, y = xy or self.scene.goal_xy
        r = self.http.post("/api/ugvs/ugv1/goal", json={"x": x, "y": y}, headers=self.auth)
        assert r.status_code == 202, r.text
        body: dict[str, Any] = r.json()
        return body

    def metric(self, name: str) -> float:
        """One value from the server's Prometheus /metrics: ``name`` may carry labels,
        as in ``ispace_peers_closed_total{peer="ugv",reason="too_slow"}``."""
        for line in self.http.get("/metrics", headers=self.auth).text.splitlines():
            if line.startswith(name + " "):
                return float(line.split()[1])
        raise KeyError(name)

    def status(self) -> dict[str, Any]:
        body: dict[str, Any] = self.http.get("/api/ugvs/ugv1", headers=self.auth).json()
        return body

    def truth(self) -> dict[str, Any] | None:
        """The UGV's true pose and twist, read from its own endpoint."""
        with connect(f"ws://127.0.0.1:{self.truth_port}", open_timeout=2, proxy=None) as ws:
            found: dict[str, Any] | None = json.loads(ws.recv(timeout=2))
            return found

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


class StalledPeer:
    """A token holder that opens a WebSocket with a 4 KB receive buffer and then never
    reads, while it sends ``rate`` messages a second: every other one bad (each draws
    an error reply), the others harmless, so that it is never "too many bad messages
    in a row" and the server must live with it."""

    def __init__(self, url: str, token: str, rate: float = 90.0) -> None:
        self.protocol = ClientProtocol(parse_uri(url))
        self.sock = socket.socket()
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_RCVBUF, 4096)
        uri = parse_uri(url)
        self.sock.connect((uri.host, uri.port))
        request = self.protocol.connect()
        request.headers["Authorization"] = f"Bearer {token}"
        self.protocol.send_request(request)
        self._flush()
        response = b""
        while b"\r\n\r\n" not in response:  # the handshake is the last thing it reads
            response += self.sock.recv(1)
        self.protocol.receive_data(response)
        assert b" 101 " in response.split(b"\r\n")[0], response
        self.rate = rate
        self.sent = 0
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._spam, daemon=True)
        if rate > 0:
            self._thread.start()

    def _flush(self) -> None:
        for chunk in self.protocol.data_to_send():
            self.sock.sendall(chunk)

    def _spam(self) -> None:
        harmless = b'{"type": "error", "code": "x", "message": "' + b"x" * 900 + b'"}'
        # An unknown key of 990 four-byte characters: the reply names it, so each
        # message draws a ~4 kB reply, as in the review.
        bad = (
            '{"type": "ack", "seq": 1, "t_recv": 1, "t_apply": 1, "' + "\U0001f600" * 990 + '": 1}'
        ).encode()
        while not self._stop.wait(1.0 / self.rate):
            self.protocol.send_text(bad if self.sent % 2 else harmless)
            try:
                self._flush()
            except OSError:  # the server closed us
                return
            self.sent += 1

    def close(self) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join(timeout=2)
        self.sock.close()
