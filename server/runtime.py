"""The server's live state: workspace, one Navigator per UGV, links, runs and metrics.

This is the glue between the sans-I/O cores and the FastAPI shell: the routes call
these coroutines, and CPU-heavy work (edge detection, factorizing the field, planning)
goes to a worker thread so frames and commands keep flowing.
"""

from __future__ import annotations

import asyncio
import itertools
import logging
import math
import time
from collections import OrderedDict
from dataclasses import dataclass, field
from typing import Any, Protocol

import numpy as np
import numpy.typing as npt
from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram

from server.control.gsm import GainScheduler, GsmOptions
from server.navigator import (
    ACTIVE_STATES,
    Command,
    LinkTooSlow,
    Navigator,
    NavState,
    PlanResult,
)
from server.planning.goal_check import goal_cell, map_cell
from server.planning.hpf import HarmonicPlanner
from server.planning.interfaces import Plan
from server.planning.path_error import distance_to_path
from server.run_summary import summarize
from server.settings import ServerSettings
from server.store import RunStore, StoreUnavailable
from server.telemetry import TelemetryHub
from server.vision.edges import detect_edges
from server.vision.images import declared_size, decode_image
from server.vision.obstacles import ObstacleMap, build_obstacle_map
from shared.clock import ClockSync
from shared.errors import BadImage, IspaceError
from shared.geometry import GridGeometry
from shared.wire import AckMsg, CommandMsg, SyncMsg, WireError, decode_frame, encode_json

log = logging.getLogger("ispace.server")
SENT_LOG = 64
FRAME_TIMEOUT_S = 0.5
ACK_WAIT_S = 0.5  # a sample waits this long for its ack; then it is stored without truth
ACK_WAIT_MAX_S = 2.0
STORE_RETRY_S = 1.0  # a run the store could not complete is tried again this much later
SPEED_SMOOTHING_S = 0.3
# A frame from further ahead than this is refused: clocks synchronized to a few ms leave
# no honest frame in the future, and one far-future frame would make every later one
# look out of order.
MAX_CAPTURE_AHEAD_S = 0.5
LINK_VERDICTS = 3  # acknowledgements in a row that make a link too slow, or fast again


class Sender(Protocol):
    """Where the frame loop offers a UGV's commands (its :class:`server.peers.Outbox`):
    offering never waits, so no peer can hold the loop up."""

    def put_latest(self, slot: str, data: str) -> None: ...


class NotReady(IspaceError):
    """The request needs something the server does not have yet (a camera frame)."""

    code = "not_ready"


class UnknownUGV(IspaceError):
    code = "unknown_ugv"


class UGVBusy(IspaceError):
    code = "ugv_busy"


class GoalCancelled(IspaceError):
    """A goal cancelled (Stop) before its plan was ready."""

    code = "goal_cancelled"


class WorkspaceBusy(IspaceError):
    """Another workspace image is being processed: one at a time keeps memory bounded."""

    code = "workspace_busy"


class WorkspaceReplaced(IspaceError):
    """The run ended because a new workspace image replaced the map it was planned on."""

    code = "workspace_replaced"


@dataclass
class ClosingRun:
    """A run that has ended but whose last commands are still in flight: their samples
    wait for their acknowledgements (the true pose) until ``deadline`` (time.time())."""

    run_id: int
    ugv_id: str
    state: str
    reference: npt.NDArray[np.float64] | None
    final: dict[str, Any]
    deadline: float
    retry_at: float = 0.0  # after the store failed to take it


@dataclass
class UGVLink:
    """The server's view of one UGV."""

    ugv_id: str
    navigator: Navigator
    sender: Sender | None = None
    run_id: int | None = None
    sent: OrderedDict[int, float] = field(default_factory=OrderedDict)
    rtt_s: float | None = None
    loop_delay_s: float | None = None
    last_command: CommandMsg | None = None
    true_pose: tuple[float, float, float] | None = None
    gain: float = 1.0
    rejected: int = 0  # commands the UGV refused (stale or out of order)
    camera_latency_s: float | None = None
    # the UGV's clock, from each command and its acknowledgement (an NTP exchange)
    clock: ClockSync = field(default_factory=ClockSync)
    # samples waiting for their command's acknowledgement, by seq
    unacked: OrderedDict[int, dict[str, Any]] = field(default_factory=OrderedDict)
    speed_mps: float | None = None  # from successive pose estimates, smoothed
    _last_seen: tuple[float, float, float] | None = None  # (t_capture, x, y)
    _plan_cache: tuple[Plan, npt.NDArray[np.float64]] | None = None
    plan_version: int = 0
    # one goal at a time: planning runs in a thread between ending a run and starting one
    goal_lock: asyncio.Lock = field(default_factory=asyncio.Lock)
    command_seq: int = 0  # the number of the last command sent
    # The newest acknowledgement (seq, when it arrived): echoed in every command, so
    # that the UGV can put our clock on its own (see ugv_client.intake).
    last_ack: tuple[int, float] | None = None
    stale_in_a_row: int = 0  # acknowledgements refusing commands as too old ...
    fresh_in_a_row: int = 0  # ... and accepting them, to tell a slow link from a blip
    command_age_s: float | None = None  # the UGV's bound on the newest command's age

    def observe_pose(self, t_capture: float) -> None:
        """Update the speed estimate from the newest pose (an EMA over ~0.3 s)."""
        pose = self.navigator.pose
        if pose is None:
            self._last_seen = None
            return
        if self._last_seen is not None:
            t0, x0, y0 = self._last_seen
            dt = t_capture - t0
            if dt > 1e-3:
                speed = math.hypot(pose.x - x0, pose.y - y0) / dt
                a = min(1.0, dt / SPEED_SMOOTHING_S)
                self.speed_mps = (
                    speed
                    if self.speed_mps is None
                    else (self.speed_mps + a * (speed - self.speed_mps))
                )
        self._last_seen = (t_capture, pose.x, pose.y)

    def cache_reference(self, plan: Plan, path: npt.NDArray[np.float64]) -> None:
        self._plan_cache = (plan, path)
        self.plan_version += 1

    def reference_path(self) -> npt.NDArray[np.float64] | None:
        """The current plan's ideal path (computed once per plan)."""
        plan = self.navigator.plan
        if plan is None:
            return None
        if self._plan_cache is None or self._plan_cache[0] is not plan:
            self.cache_reference(plan, plan.reference_path())
        assert self._plan_cache is not None
        return self._plan_cache[1]

    def distance_error_m(self) -> float | None:
        path, pose = self.reference_path(), self.navigator.pose
        if path is None or pose is None or len(path) == 0:
            return None
        return distance_to_path((pose.x, pose.y), path)

    def status(self) -> dict[str, Any]:
        nav = self.navigator
        pose = nav.pose
        goal = nav.goal_xy
        cmd = self.last_command
        return {
            "id": self.ugv_id,
            "connected": self.sender is not None,
            "state": nav.state.value,
            "pose": None if pose is None else {"x": pose.x, "y": pose.y, "theta": pose.theta},
            "goal": None if goal is None else {"x": goal[0], "y": goal[1]},
            "distance_to_goal_m": None
            if pose is None or goal is None
            else math.hypot(pose.x - goal[0], pose.y - goal[1]),
            "last_command": None if cmd is None else cmd.model_dump(),
            "rtt_s": self.rtt_s,
            "loop_delay_s": self.loop_delay_s,
            "gain": self.gain,
            "commands_rejected": self.rejected,
            "command_age_s": self.command_age_s,
            "camera_latency_s": self.camera_latency_s,
            "ugv_clock_offset_s": self.clock.offset_s,
            "estimated_loop_delay_s": (nav.gsm.loop_delay_s if nav.gsm is not None else None),
            "run_id": self.run_id,
            "error": str(nav.last_error) if nav.last_error is not None else None,
            "speed_mps": self.speed_mps,
            "distance_error_m": self.distance_error_m(),
            "plan_version": self.plan_version if self.reference_path() is not None else None,
            "reference": self._reference(),
            "true_pose": None
            if self.true_pose is None
            else dict(zip(("x", "y", "theta"), self.true_pose, strict=True)),
        }

    def _reference(self) -> dict[str, Any] | None:
        """Where the controller is steering: the reference point and its look-ahead."""
        out = self.navigator.last_output
        if out is None or self.navigator.state != NavState.NAVIGATING:
            return None
        return {
            "x": out.reference_xy[0],
            "y": out.reference_xy[1],
            "steps": out.steps,
            "lookahead_m": out.lookahead_m,
            "curvature": out.curvature,
        }


class Metrics:
    def __init__(self) -> None:
        self.registry = CollectorRegistry()
        self.frames = Counter(
            "ispace_frames_total", "Camera frames received", registry=self.registry
        )
        self.bad_frames = Counter(
            "ispace_bad_frames_total", "Frames refused", registry=self.registry
        )
        self.unsynced_frames = Counter(
            "ispace_unsynced_frames_total",
            "Frames skipped while a new camera connection's clock was not yet synchronized",
            registry=self.registry,
        )
        self.commands = Counter("ispace_commands_total", "Commands sent", registry=self.registry)
        self.processing = Histogram(
            "ispace_frame_processing_seconds",
            "Frame received to command sent",
            buckets=(0.0005, 0.001, 0.002, 0.005, 0.01, 0.02, 0.05, 0.1),
            registry=self.registry,
        )
        self.rtt = Gauge("ispace_rtt_seconds", "Round-trip time to the UGV", registry=self.registry)
        self.gain = Gauge("ispace_gain", "Current GSM gain", registry=self.registry)
        self.loop_delay = Gauge(
            "ispace_loop_delay_seconds", "Frame capture to command applied", registry=self.registry
        )
        self.camera_latency = Gauge(
            "ispace_camera_latency_seconds", "Frame capture to received", registry=self.registry
        )
        self.camera_clock_offset = Gauge(
            "ispace_camera_clock_offset_seconds",
            "Camera clock minus the server's (NTP-style estimate)",
            registry=self.registry,
        )
        self.rejected = Counter(
            "ispace_commands_rejected_total",
            "Commands the UGV refused as stale or out of order",
            registry=self.registry,
        )
        self.peers_closed = Counter(
            "ispace_peers_closed_total",
            "WebSocket peers closed by the server, by kind of peer and reason",
            ["peer", "reason"],
            registry=self.registry,
        )
        self.interrupted_runs = Counter(
            "ispace_interrupted_runs_total",
            "Runs found open at start-up (the server had died mid-run) and closed",
            registry=self.registry,
        )


class ServerRuntime:
    def __init__(self, settings: ServerSettings) -> None:
        self.settings = settings
        self.store = RunStore(settings.db_path, settings.flush_interval_s)
        self.metrics = Metrics()
        self.geometry: GridGeometry | None = None
        self.obstacles: ObstacleMap | None = None
        self.planner: HarmonicPlanner | None = None
        self.ugvs: dict[str, UGVLink] = {}
        self.last_frame = -math.inf  # time.monotonic() of the last good frame
        self.frame_shape: tuple[int, int] | None = None  # (height, width) of the camera's frames
        self.telemetry = TelemetryHub(settings.telemetry_status_hz, settings.telemetry_frame_hz)
        self.workspace_version = 0  # bumped whenever the obstacle map changes
        self.closing: list[ClosingRun] = []
        self._camera_sources = itertools.count(1)
        self._uploading = False
        self._cameras = 0  # camera connections open now
        self.close_interrupted_runs()

    def close_interrupted_runs(self) -> list[int]:
        """Close every run the store holds open: at start-up, those are runs a crash
        interrupted. Each ends as ``interrupted`` when its last sample was stored, with
        metrics from the samples that were (the ideal path died with the process)."""
        closed = []
        for run in self.store.open_runs():
            run_id = int(run["run_id"])
            samples = self.store.samples(run_id)
            metrics = {**summarize(samples, None), "final": None}
            ended = run["last_sample_t"] if run["last_sample_t"] is not None else run["started_at"]
            self.store.end_run(run_id, "interrupted", metrics, ended_at=float(ended))
            self.metrics.interrupted_runs.inc()
            closed.append(run_id)
        if closed:
            log.warning("closed %d run(s) left open by an earlier server: %s", len(closed), closed)
        return closed

    def close(self) -> None:
        for link in self.ugvs.values():
            self._end_run(link, "server_stopped")
        try:
            self.finish_runs(force=True)
        finally:
            self.store.close()

    # -- workspace ------------------------------------------------------------------
    def _geometry_for(self, shape: tuple[int, ...]) -> GridGeometry:
        s = self.settings
        return GridGeometry.from_workspace_size(
            int(shape[0]), int(shape[1]), (s.workspace_width_m, s.workspace_height_m)
        )

    async def upload_workspace(self, data: bytes) -> dict[str, Any]:
        """Replace the workspace with an empty-workspace image; the old one stays on error."""
        if len(data) > self.settings.max_upload_bytes:
            raise BadImage(f"upload of {len(data)} bytes exceeds {self.settings.max_upload_bytes}")
        if self._uploading:
            raise WorkspaceBusy(
                "another workspace image is being processed; send this one when it is done"
            )
        self._uploading = True
        try:
            return await self._upload_workspace(data)
        finally:
            self._uploading = False

    async def _upload_workspace(self, data: bytes) -> dict[str, Any]:

        def work() -> tuple[GridGeometry, ObstacleMap, HarmonicPlanner]:
            self._check_pixels(declared_size(data), "workspace image")
            image = decode_image(data)
            live = time.monotonic() - self.last_frame < 4 * FRAME_TIMEOUT_S
            if live and self.frame_shape is not None and image.shape[:2] != self.frame_shape:
                (fh, fw), (ih, iw) = self.frame_shape, image.shape[:2]
                raise BadImage(
                    f"the camera's frames are {fw}x{fh} px and this image is {iw}x{ih} px: "
                    "upload the camera's own view of the empty workspace"
                )
            geometry = self._geometry_for(image.shape)
            obstacles = build_obstacle_map(detect_edges(image), geometry)
            return geometry, obstacles, HarmonicPlanner(obstacles.free, geometry)

        geometry, obstacles, planner = await asyncio.to_thread(work)
        self.geometry, self.obstacles, self.planner = geometry, obstacles, planner
        self.workspace_version += 1
        for link in self.ugvs.values():
            running = link.run_id is not None
            self._end_run(link, "workspace_replaced")
            link.navigator = self._new_navigator(keep=link.navigator)
            if link.sender is None:
                link.navigator.on_link_down()
            if running:
                link.navigator.last_error = WorkspaceReplaced(
                    "a new workspace image replaced the map mid-run, so the UGV stopped; "
                    "set the goal again"
                )
        return {
            "width_px": geometry.width,
            "height_px": geometry.height,
            "resolution_m": geometry.resolution_m,
            "obstacle_fraction": obstacles.obstacle_fraction,
            "free_fraction": float(obstacles.free.mean()),
        }

    def _check_pixels(self, size: tuple[int, int], what: str) -> None:
        """Refuse an image of ``size`` (width, height) that the field may not be planned
        on (see the setting ``max_workspace_pixels``), before it is decoded."""
        limit, (width, height) = self.settings.max_workspace_pixels, size
        if width * height > limit:
            raise BadImage(
                f"the {what} is {width}x{height} px; this server plans on at "
                f"most {limit} px (ISPACE_SERVER_MAX_WORKSPACE_PIXELS)"
            )

    def _new_navigator(self, keep: Navigator | None = None) -> Navigator:
        assert self.geometry is not None
        gsm = None
        if self.settings.gsm:
            gsm = GainScheduler(options=GsmOptions(schedule=True, predict=self.settings.predict))
        nav = Navigator(self.geometry, gsm=gsm)
        if self.obstacles is not None:
            nav.set_obstacle_map(self.obstacles)
            nav._planner = self.planner  # the factorization made at upload
        if keep is not None:
            nav.pose = keep.pose
        return nav

    # -- UGVs and goals -----------------------------------------------------------------
    def link(self, ugv_id: str, create: bool = False) -> UGVLink:
        if ugv_id not in self.ugvs:
            if not create:
                raise UnknownUGV(f"no UGV {ugv_id!r} has connected")
            if self.geometry is None:
                self.geometry = self._geometry_for((240, 320))
            self.ugvs[ugv_id] = UGVLink(ugv_id, self._new_navigator())
        return self.ugvs[ugv_id]

    def ugv_connected(self, ugv_id: str, sender: Sender) -> UGVLink:
        """Attach a UGV's command connection; UGVBusy if one is attached already (a
        second client with the same id must not steal the UGV's commands), or if the
        server already follows as many UGVs as it may (each costs work on every frame)."""
        if ugv_id not in self.ugvs and len(self.ugvs) >= self.settings.max_ugvs:
            self._prune_links()
            if len(self.ugvs) >= self.settings.max_ugvs:
                raise UGVBusy(
                    f"the server already follows {len(self.ugvs)} UGVs, its limit "
                    "(ISPACE_SERVER_MAX_UGVS)"
                )
        link = self.link(ugv_id, create=True)
        if link.sender is not None:
            raise UGVBusy(f"UGV {ugv_id!r} is already connected: one connection per UGV")
        link.sender = sender
        link.navigator.on_link_up()
        return link

    def ugv_disconnected(self, link: UGVLink, sender: Sender) -> None:
        if link.sender is sender:
            link.sender = None
            link.navigator.on_link_down()
            self._prune_links()

    def _prune_links(self) -> None:
        """Forget UGVs that are gone and have nothing under way: no goal being pursued,
        no run, no sample waiting for its acknowledgement."""
        closing = {run.ugv_id for run in self.closing}
        for ugv_id, link in list(self.ugvs.items()):
            pursuing = link.navigator.state in ACTIVE_STATES
            pending = link.run_id is not None or link.unacked or ugv_id in closing
            if link.sender is None and not pursuing and not pending:
                del self.ugvs[ugv_id]

    async def set_goal(self, ugv_id: str, goal: tuple[float, float]) -> dict[str, Any]:
        link = self.link(ugv_id)
        async with link.goal_lock:
            return await self._set_goal(link, goal)

    async def _set_goal(self, link: UGVLink, goal: tuple[float, float]) -> dict[str, Any]:
        nav = link.navigator
        if self.geometry is not None:
            map_cell(self.geometry, goal, "goal")
        if nav.pose is None or nav.obstacles is None:
            raise NotReady("the UGV has not been seen by the camera yet; try again shortly")
        goal_cell(nav.obstacles.free, nav.geometry, goal)  # refused: the current run goes on
        self._end_run(link, "replaced")
        nav.set_goal(goal)
        job = nav.next_job()
        assert job is not None

        def plan() -> tuple[PlanResult, npt.NDArray[np.float64] | None]:
            # The ideal path is a streamline trace: tens of ms, so off the event loop too.
            result = job.run()
            return result, None if result.plan is None else result.plan.reference_path()

        result, ideal = await asyncio.to_thread(plan)
        if link.navigator is not nav:
            raise WorkspaceReplaced(
                "a new workspace image replaced the map while this goal was being planned; "
                "set the goal again"
            )
        nav.plan_finished(result)
        if result.error is not None:
            raise result.error
        if nav.state != NavState.NAVIGATING:
            raise GoalCancelled("the goal was cancelled while it was being planned")
        if result.plan is not None and ideal is not None:
            link.cache_reference(result.plan, ideal)
        start = (nav.pose.x, nav.pose.y, nav.pose.theta)
        try:
            link.run_id = self.store.start_run(link.ugv_id, goal, start)
        except StoreUnavailable:
            nav.cancel()  # no record, no run: a run that is not stored is not driven
            raise
        ref = link.reference_path()
        path = ref if ref is not None else np.zeros((0, 2))
        length = float(np.sum(np.hypot(*np.diff(path, axis=0).T))) if len(path) > 1 else 0.0
        return {
            "run_id": link.run_id,
            "state": nav.state.value,
            "goal": {"x": goal[0], "y": goal[1]},
            "path_length_m": length,
            "path_points": len(path),
        }

    def cancel(self, ugv_id: str) -> dict[str, Any]:
        link = self.link(ugv_id)
        self._end_run(link, "cancelled")
        link.navigator.cancel()
        return link.status()

    def _store_unacked(self, link: UGVLink, older_than: float = math.inf) -> None:
        """Store samples whose acknowledgement has not come in time, without truth."""
        while link.unacked:
            seq, sample = next(iter(link.unacked.items()))
            if sample["t"] > older_than:
                break
            del link.unacked[seq]
            self.store.add_sample(sample)

    def _ack_wait_s(self, link: UGVLink) -> float:
        """How long a sample waits for its acknowledgement: a little longer than a round
        trip, so that under injected delay samples still get their truth; never so long
        that a kill loses much."""
        return min(ACK_WAIT_MAX_S, max(ACK_WAIT_S, 1.5 * (link.rtt_s or 0.0)))

    def _end_run(self, link: UGVLink, state: str) -> None:
        """End the link's run. Its record is completed by :meth:`finish_runs` once the
        commands still in flight are acknowledged (or have waited long enough)."""
        if link.run_id is None:
            return
        self.closing.append(
            ClosingRun(
                run_id=link.run_id,
                ugv_id=link.ugv_id,
                state=state,
                reference=link.reference_path(),
                final=link.status(),
                deadline=time.time() + self._ack_wait_s(link),
            )
        )
        link.run_id = None

    def finish_runs(self, force: bool = False) -> None:
        """Store what ended runs still wait for, then their end state and metrics: when
        every sample is acknowledged, at the deadline, or now with ``force``."""
        now = time.time()
        for run in list(self.closing):
            link = self.ugvs.get(run.ugv_id)
            unacked: dict[int, dict[str, Any]] = link.unacked if link is not None else {}
            waiting = [seq for seq, sample in unacked.items() if sample["run_id"] == run.run_id]
            if not force and (now < run.retry_at or (waiting and now < run.deadline)):
                continue
            for seq in waiting:
                self.store.add_sample(unacked.pop(seq))
            try:
                metrics = summarize(self.store.samples(run.run_id), run.reference)
                self.store.end_run(run.run_id, run.state, {**metrics, "final": run.final})
            except StoreUnavailable as err:
                log.warning("run %d not completed yet: %s", run.run_id, err)
                run.retry_at = now + STORE_RETRY_S
                continue
            self.closing.remove(run)

    def _judge_link(self, link: UGVLink, ack: AckMsg) -> None:
        """A link whose commands the UGV keeps refusing as too old is too slow to drive
        on; a few accepted in a row make it usable again (one odd ack changes nothing)."""
        if ack.verdict == "stale":
            link.stale_in_a_row, link.fresh_in_a_row = link.stale_in_a_row + 1, 0
        elif ack.accepted:
            link.stale_in_a_row, link.fresh_in_a_row = 0, link.fresh_in_a_row + 1
        nav = link.navigator
        if link.stale_in_a_row >= LINK_VERDICTS and nav.link_too_slow is None:
            age = "" if ack.age_s is None else f" may be {ack.age_s:.2f} s old and"
            nav.on_link_too_slow(
                LinkTooSlow(
                    f"the UGV refuses the commands: they{age} are older than its limit "
                    "(ISPACE_UGV_MAX_AGE_S); it stays stopped until the link is faster"
                )
            )
        elif link.fresh_in_a_row >= LINK_VERDICTS and nav.link_too_slow is not None:
            nav.on_link_fast()

    # -- telemetry ------------------------------------------------------------------
    def workspace_info(self) -> dict[str, Any] | None:
        geo = self.geometry
        if geo is None:
            return None
        obstacles = self.obstacles or next(
            (lk.navigator.obstacles for lk in self.ugvs.values() if lk.navigator.obstacles), None
        )
        return {
            "version": self.workspace_version,
            "width_px": geo.width,
            "height_px": geo.height,
            "resolution_m": geo.resolution_m,
            "size_m": list(geo.size_m),
            "uploaded": self.obstacles is not None,
            "has_map": obstacles is not None,
        }

    def telemetry_status(self) -> dict[str, Any]:
        return {
            "type": "status",
            "t": time.time(),
            "workspace": self.workspace_info(),
            "camera_connected": time.monotonic() - self.last_frame < FRAME_TIMEOUT_S,
            "ugvs": [link.status() for link in self.ugvs.values()],
        }

    def publish_telemetry(self, jpeg: bytes | None = None) -> None:
        try:
            self.telemetry.publish(time.monotonic(), self.telemetry_status, jpeg)
        except ValueError:  # a non-finite number in the status: skip this tick, never the loop
            log.exception("telemetry status could not be encoded")

    # -- the camera stream ---------------------------------------------------------
    def new_camera_source(self) -> int:
        """A number for a new camera connection (see :meth:`on_frame`)."""
        self._cameras += 1
        return next(self._camera_sources)

    def camera_disconnected(self) -> None:
        """A camera connection closed. With none left, no UGV can be seen: stop them
        all now, rather than when the frame timeout and their watchdogs run out."""
        self._cameras = max(0, self._cameras - 1)
        if self._cameras:
            return
        for link in list(self.ugvs.values()):
            link.navigator.on_frames_stopped()
            self._send(link, None)
        self.publish_telemetry()

    async def on_frame(
        self, data: bytes, clock: ClockSync | None = None, source: int = 0, use: bool = True
    ) -> None:
        """One camera frame; ``clock`` is its connection's estimate of the camera's clock,
        which puts the capture time on ours. ``source`` names the connection: frame
        numbers are only compared within one (a camera that reconnects starts again).
        With ``use`` false the frame is checked (a bad one still raises) but not acted
        on: its capture time cannot be put on our clock yet."""
        t_recv = time.perf_counter()
        seq, t_camera, jpeg = decode_frame(data)
        t_capture = clock.to_local(t_camera) if clock is not None else t_camera
        ahead = t_capture - time.time()
        if ahead > MAX_CAPTURE_AHEAD_S:
            raise WireError(
                f"the frame was captured {ahead:.2f} s in the server's future: the camera's "
                "clock is off and not synchronized (a camera must answer clock-sync requests)"
            )
        image = await self._decode_frame(jpeg)
        if not use:
            self.metrics.unsynced_frames.inc()
            return
        if self.geometry is None or image.shape[:2] != (self.geometry.height, self.geometry.width):
            if self.obstacles is not None:
                raise BadImage(
                    f"frame is {image.shape[1]}x{image.shape[0]}, the workspace "
                    f"{self.geometry.width if self.geometry else '?'} px wide"
                )
            self.geometry = self._geometry_for(image.shape)
            for link in self.ugvs.values():
                link.navigator = self._new_navigator(keep=None)
        self.metrics.frames.inc()
        self.last_frame = time.monotonic()
        self.frame_shape = (int(image.shape[0]), int(image.shape[1]))
        for link in list(self.ugvs.values()):  # a snapshot: a UGV may leave meanwhile
            self._drive(link, image, seq, t_capture, t_recv, source)
        self.metrics.processing.observe(time.perf_counter() - t_recv)
        self.publish_telemetry(jpeg)  # after the command went out: never delays it

    async def _decode_frame(self, jpeg: bytes) -> npt.NDArray[np.uint8]:
        """A camera frame's pixels. Once the workspace's size is known, a frame that
        declares another size is refused before any decoding, and a frame of the known
        size is small enough to decode here; before that, the frame may be as large as
        ``max_workspace_pixels``, so it is decoded on a worker thread."""
        width, height = declared_size(jpeg)
        self._check_pixels((width, height), "camera frame")
        if self.obstacles is not None and self.geometry is not None:
            expected = (self.geometry.width, self.geometry.height)
            return decode_image(jpeg, expected_size=expected)
        known = self.frame_shape
        if known is not None and (width, height) == (known[1], known[0]):
            return decode_image(jpeg, expected_size=(width, height))
        return await asyncio.to_thread(decode_image, jpeg)

    def _drive(
        self,
        link: UGVLink,
        image: npt.NDArray[np.uint8],
        frame_seq: int,
        t_capture: float,
        t_recv: float,
        source: int = 0,
    ) -> None:
        nav = link.navigator
        before = nav.state
        received = time.time()
        link.camera_latency_s = received - t_capture
        self.metrics.camera_latency.set(link.camera_latency_s)
        command = nav.on_frame(image, frame_seq, t_capture, now=received, source=source)
        if command is None:
            return  # the GSM dropped a stale or out-of-order frame
        link.observe_pose(t_capture)
        now = time.time()
        link.gain = command.gain
        self.metrics.gain.set(command.gain)
        seq = self._send(link, command, t_capture, now)
        processing = time.perf_counter() - t_recv  # frame received to command sent
        if link.run_id is not None:
            pose = nav.pose
            # The sample waits (briefly) for this command's acknowledgement, which carries
            # the simulated UGV's true pose at the moment it applied the command: scoring
            # then compares estimate and truth at (nearly) the same instant.
            link.unacked[seq] = {
                "run_id": link.run_id,
                "t": now,
                "seq": seq,
                "t_capture": t_capture,  # not a column: for the loop delay when acked
                "est_x": pose.x if pose else None,
                "est_y": pose.y if pose else None,
                "est_theta": pose.theta if pose else None,
                "linear_x": command.linear_x,
                "angular_z": command.angular_z,
                "loop_delay_s": None,
                "rtt_s": None,
                "gain": link.gain,
                "state": nav.state.value,
                "processing_s": processing,
                "camera_latency_s": link.camera_latency_s,
            }
            self._store_unacked(link, older_than=now - self._ack_wait_s(link))
            if nav.state in (NavState.ARRIVED, NavState.UNREACHABLE) and before != nav.state:
                self._end_run(link, nav.state.value)

    def _send(
        self,
        link: UGVLink,
        command: Command | None,
        t_capture: float | None = None,
        now: float | None = None,
    ) -> int:
        """Number ``command`` (None: a stop) and offer it to the UGV; its seq."""
        now = time.time() if now is None else now
        # Commands are numbered here, not by the camera's frame number: a camera that
        # reconnects (or a forged frame) must not make the UGV's intake see old numbers.
        link.command_seq += 1
        seq = link.command_seq
        msg = CommandMsg(
            seq=seq,
            t_capture=now if t_capture is None else t_capture,
            t_sent=now,
            linear_x=0.0 if command is None else command.linear_x,
            angular_z=0.0 if command is None else command.angular_z,
            gain=link.gain if command is None else command.gain,
            ack_seq=None if link.last_ack is None else link.last_ack[0],
            t_ack_recv=None if link.last_ack is None else link.last_ack[1],
        )
        link.last_command = msg
        if link.sender is not None:
            link.sent[seq] = now
            while len(link.sent) > SENT_LOG:
                link.sent.popitem(last=False)
            # Newest wins: a command still unsent when the next frame's is ready is
            # worthless, so it is replaced rather than queued.
            link.sender.put_latest("cmd", encode_json(msg))
            self.metrics.commands.inc()
        return seq

    async def watch_links(self, timeout_s: float = FRAME_TIMEOUT_S) -> None:
        """Four times per ``timeout_s``: store the samples whose acknowledgement never
        came, complete ended runs, and declare the UGV lost when frames stop (the camera
        died or its link did)."""
        while True:
            await asyncio.sleep(timeout_s / 4)
            now = time.time()
            for link in self.ugvs.values():
                self._store_unacked(link, older_than=now - self._ack_wait_s(link))
            self.finish_runs()
            self._prune_links()
            if time.monotonic() - self.last_frame > timeout_s:
                for link in self.ugvs.values():
                    link.navigator.on_frames_stopped()
                self.publish_telemetry()  # dashboards still learn the state without frames

    # -- clocks ---------------------------------------------------------------------
    def sync_request(self) -> SyncMsg:
        return SyncMsg(t1=time.time())

    def on_sync(self, reply: SyncMsg, clock: ClockSync) -> None:
        """A camera's answer to :meth:`sync_request`, into its connection's ``clock``."""
        if reply.t2 is None or reply.t3 is None:
            raise WireError("a clock-sync reply needs t2 and t3 (the camera's receive and send)")
        clock.add(reply.t1, reply.t2, reply.t3, time.time())
        if clock.offset_s is not None:
            self.metrics.camera_clock_offset.set(clock.offset_s)

    def on_ack(self, link: UGVLink, ack: AckMsg) -> None:
        now = time.time()
        sent = link.sent.pop(ack.seq, None)
        if sent is not None:
            link.last_ack = (ack.seq, now)
        if not ack.accepted:
            self.metrics.rejected.inc()
            link.rejected += 1
        link.command_age_s = ack.age_s
        self._judge_link(link, ack)
        if sent is not None:
            link.clock.add(sent, ack.t_recv, ack.t_apply, now)
            link.rtt_s = now - sent
            self.metrics.rtt.set(link.rtt_s)
            if link.navigator.gsm is not None:
                link.navigator.gsm.on_rtt(link.rtt_s)
        if link.last_command is not None and ack.seq == link.last_command.seq:
            link.loop_delay_s = link.clock.to_local(ack.t_apply) - link.last_command.t_capture
            self.metrics.loop_delay.set(link.loop_delay_s)
        if ack.true_x is not None and ack.true_y is not None and ack.true_theta is not None:
            link.true_pose = (ack.true_x, ack.true_y, ack.true_theta)
        sample = link.unacked.pop(ack.seq, None)
        if sample is not None:
            sample.update(
                rtt_s=None if sent is None else now - sent,
                loop_delay_s=link.clock.to_local(ack.t_apply) - sample["t_capture"],
                true_x=ack.true_x,
                true_y=ack.true_y,
                true_theta=ack.true_theta,
            )
            self.store.add_sample(sample)
            if self.closing:
                self.finish_runs()
