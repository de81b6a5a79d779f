"""The launcher of the whole system: server, UGV and camera (and a netem proxy per link
when there is delay) as local child processes, on free loopback ports with a random
token. ``ispace demo``, the networked experiments and the integration tests use it.

It sits in ``experiments``, above the three process packages, since it starts all
three (as ``python -m ispace_cli`` subprocesses) and uploads the camera's view of the
empty workspace. Its children are always stopped: on an error, on Ctrl-C, and on
SIGTERM once ``stop_on_signals`` is installed.
"""

from __future__ import annotations

import contextlib
import math
import os
import secrets
import signal
import socket
import subprocess
import sys
import tempfile
import time
from collections.abc import Iterator, Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from types import FrameType
from typing import Any

import cv2
import httpx

from camera_sim.camera import Camera
from camera_sim.scenes import Pose, Scene
from shared.errors import InvalidParameter, ProcessNotReady
from shared.scenario import Scenario

# A kill, or the terminal closing, must stop the children too; Ctrl-C (SIGINT) already
# does, as KeyboardInterrupt. None of them may cut a stop short.
STOP_SIGNALS = (signal.SIGTERM, signal.SIGHUP)
NOT_WHILE_STOPPING = (signal.SIGTERM, signal.SIGHUP, signal.SIGINT)


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


class Children:
    """Child processes that are stopped however the demo ends."""

    def __init__(self) -> None:
        self.procs: list[subprocess.Popen[bytes]] = []

    def start(
        self, args: list[str], env: dict[str, str], log: Path, nice: int = 0
    ) -> subprocess.Popen[bytes]:
        """``ispace ARGS`` as a child, its output to ``log``, ``nice`` below this
        process in priority."""
        with log.open("wb") as out:  # the child has its own copy of the descriptor
            proc = subprocess.Popen(
                [sys.executable, "-m", "ispace_cli", *args],
                env=env,
                stdout=out,
                stderr=subprocess.STDOUT,
                preexec_fn=(lambda: os.nice(nice)) if nice else None,
            )
        self.procs.append(proc)
        return proc

    def stop(self) -> None:
        """Terminate every child, then kill any that has not ended within 5 s. A second
        signal does not interrupt this: stopping half of them would orphan the rest."""
        with signals_ignored():
            self._stop()

    def _stop(self) -> None:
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


def wait_for(check: Any, timeout: float, what: str, interval: float = 0.1) -> Any:
    """Poll ``check`` until it returns something true (its value), every ``interval``
    seconds; ProcessNotReady after ``timeout``. A check that raises because the process
    is not up yet (refused, not answering, half a reply) is tried again."""
    deadline = time.monotonic() + timeout
    last: Exception | None = None
    while time.monotonic() < deadline:
        try:
            value = check()
            if value:
                return value
        except (httpx.HTTPError, OSError, KeyError, ValueError) as exc:
            last = exc
        time.sleep(interval)
    raise ProcessNotReady(f"timed out waiting for {what}" + (f" ({last})" if last else ""))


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


@dataclass(frozen=True)
class UGVLaunch:
    """One UGV process to start: its id, start pose and the marker on its top."""

    ugv_id: str
    start: Pose
    marker: int | None = None


def fleet_of(spec: Scenario) -> list[UGVLaunch]:
    """The UGVs of a scenario, each with its marker (see ``markers_of``)."""
    from experiments.run_types import markers_of

    return [
        UGVLaunch(u.id, (u.start[0], u.start[1], math.radians(u.start[2])), m)
        for u, m in zip(spec.ugvs, markers_of(spec), strict=True)
    ]


class LocalSystem:
    """Server, UGV and camera (and a netem proxy per link when there is delay) started
    as child processes on free loopback ports with a random token; ``stop`` ends them.
    With ``scenario`` (the file ``scene`` was made from) the camera renders its movers;
    with ``ugvs``, one UGV process each, all under the one camera. ``rig_nice`` runs
    the simulated camera and UGVs that much below the server in priority: on one
    machine they take CPU that real ones, with processors of their own, would not."""

    def __init__(
        self,
        scene: Scene,
        delay_s: float = 0.0,
        jitter_s: float = 0.0,
        prefix: str = "ispace-demo-",
        scenario: Path | None = None,
        ugvs: Sequence[UGVLaunch] | None = None,
        rig_nice: int = 0,
    ) -> None:
        if delay_s < 0 or jitter_s < 0:
            raise InvalidParameter("--delay and --jitter must be >= 0")
        if rig_nice < 0:  # raising a priority needs privileges a user seldom has
            raise InvalidParameter(f"rig_nice must be >= 0 (below the server), got {rig_nice}")
        self.scene = scene
        self.ugvs = list(ugvs) if ugvs else [UGVLaunch("ugv1", scene.start)]
        self.token = secrets.token_urlsafe(24)
        self.port = free_port()
        truth_ports = [free_port() for _ in self.ugvs]
        self.work = Path(tempfile.mkdtemp(prefix=prefix))
        self.base = f"http://127.0.0.1:{self.port}"
        self.children = Children()
        env = {
            **os.environ,
            "ISPACE_TOKEN": self.token,
            "ISPACE_SERVER_DB_PATH": str(self.work / "runs.sqlite3"),
        }
        ws = f"ws://127.0.0.1:{self.port}"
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
            for ugv, truth_port in zip(self.ugvs, truth_ports, strict=True):
                x, y, theta = ugv.start
                marker = [] if ugv.marker is None else ["--marker", str(ugv.marker)]
                self.children.start(
                    [
                        "ugv",
                        "--server",
                        ugv_ws,
                        "--id",
                        ugv.ugv_id,
                        "--truth-port",
                        str(truth_port),
                        "--start",
                        f"{x},{y},{math.degrees(theta)}",
                        *marker,
                    ],
                    env,
                    self.work / ("ugv.log" if len(self.ugvs) == 1 else f"ugv-{ugv.ugv_id}.log"),
                    rig_nice,
                )
            truths = [f for p in truth_ports for f in ("--ugv-truth", f"ws://127.0.0.1:{p}")]
            self.children.start(
                [
                    "camera",
                    "--server",
                    camera_ws,
                    *truths,
                    *(
                        ["--scenario", str(scenario.resolve())]
                        if scenario is not None
                        else ["--scene", scene.name]
                    ),
                ],
                env,
                self.work / "camera.log",
                rig_nice,
            )
        except BaseException:
            self.children.stop()
            raise

    @property
    def auth(self) -> dict[str, str]:
        return {"Authorization": f"Bearer {self.token}"}

    def client(self) -> httpx.Client:
        # With the token: every /api route needs it, reads too.
        return httpx.Client(base_url=self.base, timeout=30, trust_env=False, headers=self.auth)

    def prepare(self, http: httpx.Client) -> dict[str, Any]:
        """Wait for the server, upload the empty workspace, wait until each UGV is seen
        and acts on commands (its clock synced: until then it is held still, and a goal
        set meanwhile would start its run late, one UGV of a fleet later than another)."""
        wait_for(lambda: http.get("/healthz").status_code == 200, 30, "the server")
        _, png = cv2.imencode(".png", Camera(self.scene).empty_frame())
        up = http.put(
            "/api/workspace",
            content=png.tobytes(),
            headers={**self.auth, "Content-Type": "image/png"},
        )
        up.raise_for_status()

        def ready() -> bool:
            r = http.get("/api/ugvs")
            listed = {u["id"]: u for u in r.json()["ugvs"]} if r.status_code == 200 else {}
            return all(
                u.ugv_id in listed
                and listed[u.ugv_id]["pose"] is not None
                and listed[u.ugv_id]["synced"]
                for u in self.ugvs
            )

        which = "UGVs" if len(self.ugvs) > 1 else "UGV"
        wait_for(ready, 60, f"the camera to see the {which} and the {which} to sync clocks")
        summary: dict[str, Any] = up.json()
        return summary

    def stop(self) -> None:
        self.children.stop()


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


class Stopped(BaseException):
    """SIGTERM (or SIGHUP) arrived: unwinds like KeyboardInterrupt, through every
    ``finally`` that stops children, and ends the process with 128 + the signal."""

    def __init__(self, signum: int) -> None:
        super().__init__(signum)
        self.signum = signum

    @property
    def exit_status(self) -> int:
        return 128 + self.signum


@contextlib.contextmanager
def stop_on_signals() -> Iterator[None]:
    """Turn SIGTERM and SIGHUP into :class:`Stopped` while inside, so that a ``kill``
    of the launching process stops its children instead of orphaning them (the default
    action of either ends a process without running its ``finally`` blocks)."""

    def raise_stopped(signum: int, frame: FrameType | None) -> None:
        raise Stopped(signum)

    previous = {sig: signal.signal(sig, raise_stopped) for sig in STOP_SIGNALS}
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)


@contextlib.contextmanager
def signals_ignored() -> Iterator[None]:
    """SIGTERM, SIGHUP and SIGINT are ignored inside (in the main thread; in another
    thread, where Python cannot set handlers, nothing changes)."""
    try:
        previous = {sig: signal.signal(sig, signal.SIG_IGN) for sig in NOT_WHILE_STOPPING}
    except ValueError:  # not the main thread: signals are not ours to set
        yield
        return
    try:
        yield
    finally:
        for sig, handler in previous.items():
            signal.signal(sig, handler)
