"""The server's live state: workspace, one Navigator per UGV, links, runs and metrics.

This is the glue between the sans-I/O cores and the FastAPI shell: the routes call
these coroutines, and CPU-heavy work (edge detection, factorizing the field, planning)
goes to a worker thread so frames and commands keep flowing.
"""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import math
import os
import threading
import time
from collections.abc import Callable
from concurrent.futures import Future, ThreadPoolExecutor
from dataclasses import dataclass, field
from typing import TYPE_CHECKING, Protocol

import numpy as np
import numpy.typing as npt

from server.actions import Action, CloseRun, Send, StoreSample
from server.control.gsm import DriveModel, GsmOptions
from server.control.quadratic import QuadraticParams
from server.errors import (
    GoalCancelled,
    NotReady,
    StoreUnavailable,
    UGVBusy,
    UnknownUGV,
    WorkspaceBusy,
    WorkspaceReplaced,
)
from server.fleet import Seen, priority_key
from server.fleet_loop import locate_fleet, tell_peers
from server.metrics import Metrics
from server.nav_states import ACTIVE_STATES, NavigatorParams, NavState
from server.navigator_factory import NavigatorSpec, Workspace
from server.plan_job import PlanResult
from server.planning.goal_check import goal_cell, map_cell
from server.planning.hpf import HarmonicPlanner
from server.pose_gate import PoseGateParams
from server.rate_limit import GoalRate
from server.run_summary import summarize
from server.session import Session
from server.settings import ServerSettings
from server.status import (
    GoalAccepted,
    Point,
    StatusSnapshot,
    UGVStatus,
    UGVView,
    UploadSummary,
    View,
    WorkspaceInfo,
)
from server.store import MAP, PLAN, Retention, RunStore, pack_map, pack_path
from server.telemetry import TelemetryHub
from server.vision.edges import detect_edges
from server.vision.live import LiveObstacles
from server.vision.obstacles import ObstacleMap, build_obstacle_map, check_image_size
from shared.clock import ClockSync
from shared.errors import BadImage
from shared.geometry import GridGeometry
from shared.images import declared_size, decode_image
from shared.wire import (
    AckMsg,
    CommandMsg,
    SyncMsg,
    Verdict,
    WireError,
    decode_frame,
    encode_json,
)

if TYPE_CHECKING:
    from server.viz.live import FoxglovePublisher

log = logging.getLogger("ispace.server")
FRAME_TIMEOUT_S = 0.5
# A frame from further ahead than this is refused: clocks synchronized to a few ms leave
# no honest frame in the future, and one far-future frame would make every later one
# look out of order.
MAX_CAPTURE_AHEAD_S = 0.5


class Sender(Protocol):
    """Where the frame loop offers a UGV's commands (its :class:`server.peers.Outbox`):
    offering never waits, so no peer can hold the loop up."""

    def put_latest(self, slot: str, data: str) -> None: ...
    def drop(self, reason: str, kind: str) -> None: ...


@dataclass
class UGVLink(Session):
    """One UGV's session, with what the shell attaches to it: the connection its
    commands are offered to, and the lock that keeps its goals one at a time."""

    sender: Sender | None = None
    # one goal at a time: planning runs in a thread between ending a run and starting one
    goal_lock: asyncio.Lock = field(default_factory=asyncio.Lock)

    @property
    def connected(self) -> bool:
        return self.sender is not None


@dataclass(frozen=True)
class AdmittedFrame:
    """A frame that passed :meth:`ServerRuntime.admit_frame`'s checks, not yet decoded."""

    seq: int
    t_capture: float  # on the server's clock
    jpeg: bytes


class ServerRuntime:
    def __init__(self, settings: ServerSettings, clock: Callable[[], float] = time.time) -> None:
        self.settings = settings
        self.spec = self._navigator_spec()
        # The server's clock (wall time: it is compared with the camera's and the
        # UGV's); a test may drive the runtime on another.
        self.clock = clock
        retention = Retention(settings.keep_runs, settings.keep_days)
        self.store = RunStore(settings.db_path, settings.flush_interval_s, retention)
        # What the API bounds: goals per UGV, and one export by a child process at a
        # time (server.api.runs: a long run's).
        self.goal_rate = GoalRate(settings.goal_rate_hz, settings.goal_burst, time.monotonic)
        self.export_slot = threading.BoundedSemaphore(1)
        self.metrics = Metrics()
        self.geometry: GridGeometry | None = None
        self.obstacles: ObstacleMap | None = None
        self.planner: HarmonicPlanner | None = None
        self.background: npt.NDArray[np.uint8] | None = None  # the uploaded empty workspace
        self.live: LiveObstacles | None = None  # the UGVs' one live model (see upload)
        self.ugvs: dict[str, UGVLink] = {}
        self.last_frame = -math.inf  # time.monotonic() of the last good frame
        self.frame_shape: tuple[int, int] | None = None  # (height, width) of the camera's frames
        self.telemetry = TelemetryHub(settings.telemetry_status_hz, settings.telemetry_frame_hz)
        self.workspace_version = 0  # bumped whenever the obstacle map changes
        self._camera_sources = itertools.count(1)
        self._frame_recorded_at = -math.inf  # capture time of the last frame recorded
        self._uploading = False
        self._cameras = 0  # camera connections open now
        # The live world's jobs, one at a time, on a thread that yields the CPU to the
        # frame loop: a re-solve is never what a command waits for.
        self._world_pool = ThreadPoolExecutor(1, "ispace-world", initializer=_lower_priority)
        self._world_tasks: set[asyncio.Task[None]] = set()
        # The Foxglove view (off by default): not even imported unless a port is set.
        self.foxglove: FoxglovePublisher | None = None
        if settings.foxglove_port is not None:
            from server.viz.live import FoxglovePublisher

            try:
                self.foxglove = FoxglovePublisher(
                    settings.host,
                    settings.foxglove_port,
                    settings.telemetry_status_hz,
                    token=settings.token,
                    origins=settings.foxglove_origins,
                    public=settings.foxglove_public,
                    server_port=settings.port,
                )
            except BaseException:
                self._world_pool.shutdown(wait=False)
                self.store.close()
                raise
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
        self._world_pool.shutdown(wait=False, cancel_futures=True)
        if self.foxglove is not None:
            self.foxglove.close()
        for link in self.ugvs.values():
            link.end_run("server_stopped", self.clock())
        try:
            self.finish_runs(force=True)
        finally:
            self.store.close()

    # -- workspace ------------------------------------------------------------------
    def _geometry_for(self, shape: tuple[int, ...]) -> GridGeometry:
        s = self.settings
        size_m = (s.workspace_width_m, s.workspace_height_m)
        check_image_size(int(shape[1]), int(shape[0]), size_m)
        return GridGeometry.from_workspace_size(int(shape[0]), int(shape[1]), size_m)

    async def upload_workspace(self, data: bytes) -> UploadSummary:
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

    async def _upload_workspace(self, data: bytes) -> UploadSummary:
        def work() -> tuple[GridGeometry, ObstacleMap, HarmonicPlanner, npt.NDArray[np.uint8]]:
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
            planner = HarmonicPlanner(obstacles.free, geometry)
            if self.settings.live_world:
                planner.prepare_live()  # here, off the event loop
            return geometry, obstacles, planner, image

        geometry, obstacles, planner, image = await asyncio.to_thread(work)
        self.geometry, self.obstacles, self.planner = geometry, obstacles, planner
        self.background = image
        # One live model for every UGV under the camera: each frame is observed once.
        live_params = NavigatorParams().live
        self.live = (
            LiveObstacles(image, obstacles, live_params)
            if self.settings.live_world and live_params is not None
            else None
        )
        self.workspace_version += 1
        workspace = self._workspace()
        for link in self.ugvs.values():
            link.use_workspace(workspace, self.clock())
        return UploadSummary(
            width_px=geometry.width,
            height_px=geometry.height,
            resolution_m=geometry.resolution_m,
            obstacle_fraction=obstacles.obstacle_fraction,
            free_fraction=float(obstacles.free.mean()),
        )

    def _check_pixels(self, size: tuple[int, int], what: str) -> None:
        """Refuse an image of ``size`` (width, height) that the field may not be planned
        on (see the setting ``max_workspace_pixels``), before it is decoded."""
        limit, (width, height) = self.settings.max_workspace_pixels, size
        if width * height > limit:
            raise BadImage(
                f"the {what} is {width}x{height} px; this server plans on at "
                f"most {limit} px (ISPACE_SERVER_MAX_WORKSPACE_PIXELS)"
            )

    def _navigator_spec(self) -> NavigatorSpec:
        """Every UGV's steering, from the settings."""
        drive = self.settings.drive()
        gsm = None
        if self.settings.gsm:
            gsm = GsmOptions(schedule=True, predict=self.settings.predict)
        params = NavigatorParams(
            blocked_wait_s=self.settings.blocked_wait_s,
            pose_gate=PoseGateParams(mode=self.settings.pose_gate),
        )
        if not self.settings.live_world:
            params = params.model_copy(update={"live": None})
        limits = QuadraticParams().for_drive(drive)
        return NavigatorSpec(limits, params, gsm, drive=DriveModel.of(drive))

    def _workspace(self) -> Workspace:
        """The map the sessions' Navigators are made on now."""
        assert self.geometry is not None
        planner = self.planner if self.obstacles is not None else None
        return Workspace(self.geometry, self.obstacles, self.background, self.live, planner)

    # -- UGVs and goals -----------------------------------------------------------------
    def link(self, ugv_id: str, create: bool = False) -> UGVLink:
        if ugv_id not in self.ugvs:
            if not create:
                raise UnknownUGV(f"no UGV {ugv_id!r} has connected")
            if self.geometry is None:
                self.geometry = self._geometry_for((240, 320))
            self.ugvs[ugv_id] = UGVLink(ugv_id, self.spec, self._workspace())
        return self.ugvs[ugv_id]

    def ugv_connected(self, ugv_id: str, sender: Sender, marker: int | None = None) -> UGVLink:
        """Attach a UGV's command connection; UGVBusy if one is attached already (a
        second client with the same id must not steal the UGV's commands), if another
        UGV carries the same ``marker`` (the fiducial marker on its top: the camera
        could not tell them apart), or if the server already follows as many UGVs as it
        may (each costs work on every frame)."""
        if ugv_id not in self.ugvs and len(self.ugvs) >= self.settings.max_ugvs:
            self._prune_links()
            if len(self.ugvs) >= self.settings.max_ugvs:
                raise UGVBusy(
                    f"the server already follows {len(self.ugvs)} UGVs, its limit "
                    "(ISPACE_SERVER_MAX_UGVS)"
                )
        # The camera tells UGVs apart by their markers, and all those without one by the
        # one disc marking: two on the disc would each be steered by the other's pose.
        other = next(
            (
                k
                for k, lk in self.ugvs.items()
                if lk.marker == marker and k != ugv_id and lk.sender is not None
            ),
            None,
        )
        if other is not None:
            if marker is None:
                raise UGVBusy(
                    f"UGV {other!r} carries the disc marking already, and the camera cannot "
                    "tell two apart: give each UGV an ArUco marker (ispace ugv --marker N)"
                )
            raise UGVBusy(
                f"marker {marker} is UGV {other!r}'s already: each UGV needs its own marker"
            )
        link = self.link(ugv_id, create=True)
        if link.sender is not None:
            raise UGVBusy(f"UGV {ugv_id!r} is already connected: one connection per UGV")
        link.sender = sender
        link.link_opened(marker)
        return link

    def ugv_disconnected(self, link: UGVLink, sender: Sender) -> None:
        if link.sender is sender:
            link.sender = None
            link.link_closed()
            self._prune_links()

    def _prune_links(self) -> None:
        """Forget UGVs that are gone and have nothing under way: no goal being pursued,
        no run, no sample waiting for its acknowledgement."""
        for ugv_id, link in list(self.ugvs.items()):
            pursuing = link.navigator.state in ACTIVE_STATES
            if link.sender is None and not pursuing and not link.pending:
                del self.ugvs[ugv_id]

    async def set_goal(self, ugv_id: str, goal: tuple[float, float]) -> GoalAccepted:
        link = self.link(ugv_id)
        async with link.goal_lock:
            return await self._set_goal(link, goal)

    async def _set_goal(self, link: UGVLink, goal: tuple[float, float]) -> GoalAccepted:
        nav = link.navigator
        if self.geometry is not None:
            map_cell(self.geometry, goal, "goal")
        if nav.pose is None or nav.obstacles is None:
            raise NotReady("the UGV has not been seen by the camera yet; try again shortly")
        goal_cell(nav.obstacles.free, nav.geometry, goal)  # refused: the current run goes on
        link.end_run("replaced", self.clock())
        job = link.set_goal(goal)
        assert job is not None

        def plan() -> tuple[PlanResult, npt.NDArray[np.float64] | None]:
            # The ideal path is a streamline trace: tens of ms, so off the event loop too.
            result = job.run()
            return result, None if result.plan is None else result.plan.reference_path()

        # On the world worker, which owns the planner's caches (the live world's
        # re-solves use them too): never two threads in one planner.
        loop = asyncio.get_running_loop()
        result, ideal = await loop.run_in_executor(self._world_pool, plan)
        if link.navigator is not nav:
            raise WorkspaceReplaced(
                "a new workspace image replaced the map while this goal was being planned; "
                "set the goal again"
            )
        link.plan_finished(result, ideal)
        if result.error is not None:
            raise result.error
        if nav.state != NavState.NAVIGATING:
            raise GoalCancelled("the goal was cancelled while it was being planned")
        start = (nav.pose.x, nav.pose.y, nav.pose.theta)
        try:
            link.start_run(self.store.start_run(link.ugv_id, goal, start))
        except StoreUnavailable:
            link.cancel()  # no record, no run: a run that is not stored is not driven
            raise
        ref = link.reference_path()
        self._keep_for_recording(link, ref)
        path = ref if ref is not None else np.zeros((0, 2))
        length = float(np.sum(np.hypot(*np.diff(path, axis=0).T))) if len(path) > 1 else 0.0
        assert link.run_id is not None
        return GoalAccepted(
            run_id=link.run_id,
            state=nav.state.value,
            goal=Point(x=goal[0], y=goal[1]),
            path_length_m=length,
            path_points=len(path),
        )

    def _keep_for_recording(self, link: UGVLink, ideal: npt.NDArray[np.float64] | None) -> None:
        """Store what the run's recording (MCAP) needs besides its samples: its ideal
        path and the map it starts on. A store that cannot take them leaves the run
        without them, not the UGV without its run."""
        obstacles, run_id, now = link.navigator.obstacles, link.run_id, self.clock()
        if run_id is None:
            return
        try:
            if ideal is not None:
                self.store.add_run_data(run_id, PLAN, now, pack_path(ideal))
            if obstacles is not None:
                packed = pack_map(
                    obstacles.obstacles, obstacles.free, obstacles.geometry.resolution_m
                )
                self.store.add_run_data(run_id, MAP, now, packed)
        except StoreUnavailable as err:
            log.warning("run %d is recorded without its plan and map: %s", run_id, err)

    def _record_frame(self, t_capture: float, jpeg: bytes) -> None:
        """Keep the frame for the recordings of the runs going on, if frame recording
        is on (``record_frames_hz``), at most at that rate."""
        hz = self.settings.record_frames_hz
        if hz <= 0 or t_capture - self._frame_recorded_at < 1.0 / hz:
            return
        if any(link.run_id is not None for link in self.ugvs.values()):
            self._frame_recorded_at = t_capture
            self.store.add_frame(t_capture, jpeg)

    def cancel(self, ugv_id: str) -> UGVStatus:
        link = self.link(ugv_id)
        link.end_run("cancelled", self.clock())
        link.cancel()
        return link.snapshot()

    def _carry_out(self, link: UGVLink, actions: list[Action]) -> None:
        """Do what a session's input called for (:data:`server.session.Action`)."""
        for action in actions:
            if isinstance(action, Send):
                self._offer(link, action.msg)
            elif isinstance(action, StoreSample):
                self.store.add_sample(action.sample)
            else:
                self._close_run(link, action)

    def _close_run(self, link: UGVLink, close: CloseRun) -> None:
        """Store an ended run's last samples, then its end state and metrics; a store
        that cannot take them now gets the run again shortly."""
        run, now = close.run, self.clock()
        for sample in close.samples:
            self.store.add_sample(sample)
        try:
            metrics = summarize(self.store.samples(run.run_id), run.reference)
            self.store.end_run(run.run_id, run.state, {**metrics, "final": run.final})
        except StoreUnavailable as err:
            log.warning("run %d not completed yet: %s", run.run_id, err)
            link.retry_later(run, now)
            return
        link.run_closed(run)

    def finish_runs(self, force: bool = False) -> None:
        """Store what time alone calls for (:meth:`Session.tick`): the samples whose
        acknowledgement never came, and the ended runs ready (every sample in, or
        waited long enough; all now with ``force``)."""
        now = self.clock()
        for link in list(self.ugvs.values()):
            self._carry_out(link, link.tick(now, force))

    # -- telemetry ------------------------------------------------------------------
    def current_map(self) -> ObstacleMap | None:
        """The uploaded map, else the one a Navigator took from the first frame."""
        return self.obstacles or next(
            (lk.navigator.obstacles for lk in self.ugvs.values() if lk.navigator.obstacles), None
        )

    def workspace_info(self) -> WorkspaceInfo | None:
        geo = self.geometry
        if geo is None:
            return None
        obstacles = self.current_map()
        return WorkspaceInfo(
            version=self.workspace_version,
            width_px=geo.width,
            height_px=geo.height,
            resolution_m=geo.resolution_m,
            size_m=list(geo.size_m),
            uploaded=self.obstacles is not None,
            has_map=obstacles is not None,
        )

    def ugv_status(self, ugv_id: str) -> UGVStatus:
        """A UGV's newest status snapshot (:meth:`Session.snapshot`); UnknownUGV if it
        never connected or was forgotten."""
        return self.link(ugv_id).snapshot()

    def ugv_statuses(self) -> list[UGVStatus]:
        """Every UGV's, first the highest priority (the lowest id in natural order)."""
        links = sorted(self.ugvs.values(), key=lambda lk: priority_key(lk.ugv_id))
        return [link.snapshot() for link in links]

    def status_snapshot(self) -> StatusSnapshot:
        """The whole server's status now: what the telemetry stream and the Foxglove
        view send. Cheap: each UGV's part is its session's snapshot."""
        return StatusSnapshot(
            t=self.clock(),
            workspace=self.workspace_info(),
            camera_connected=time.monotonic() - self.last_frame < FRAME_TIMEOUT_S,
            ugvs=[link.snapshot() for link in self.ugvs.values()],
        )

    def publish_telemetry(self, jpeg: bytes | None = None) -> None:
        try:
            self.telemetry.publish(
                time.monotonic(), lambda: self.status_snapshot().model_dump(), jpeg
            )
        except ValueError:  # a non-finite number in the status: skip this tick, never the loop
            log.exception("telemetry status could not be encoded")
        if self.foxglove is not None:
            # After what the loop has pending, the sends of this frame's commands among
            # them: the view never goes before a command. It never raises.
            try:
                asyncio.get_running_loop().call_soon(self._publish_view, jpeg)
            except RuntimeError:  # no loop running: a test driving the runtime by hand
                self._publish_view(jpeg)

    def _publish_view(self, jpeg: bytes | None) -> None:
        if self.foxglove is not None:
            self.foxglove.publish(self.view(), jpeg)

    def view(self) -> View:
        """The server as a viewer sees it now (see :class:`server.status.View`)."""
        obstacles = self.current_map()
        ugvs = []
        for link in list(self.ugvs.values()):
            cmd = link.last_command
            sample = None if cmd is None else link.unacked.get(cmd.seq)
            ugvs.append(
                UGVView(
                    link.snapshot(),
                    link.navigator.pose,
                    link.reference_path(),
                    link.navigator.plan,
                    None if sample is None else sample.processing_s,
                )
            )
        return View(self.status_snapshot(), obstacles, tuple(ugvs))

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
            link.frames_stopped()
            self._carry_out(link, [link.stop_command(self.clock())])
        self.publish_telemetry()

    async def on_frame(
        self, data: bytes, clock: ClockSync | None = None, source: int = 0, use: bool = True
    ) -> None:
        """One camera frame; ``clock`` is its connection's estimate of the camera's clock,
        which puts the capture time on ours. ``source`` names the connection: frame
        numbers are only compared within one (a camera that reconnects starts again).
        With ``use`` false the frame is checked (a bad one still raises) but not acted
        on: its capture time cannot be put on our clock yet."""
        await self.process_frame(self.admit_frame(data, clock), source, use)

    def admit_frame(self, data: bytes, clock: ClockSync | None = None) -> AdmittedFrame:
        """The cheap checks of a frame, as it arrives (its envelope, its capture time on
        our clock, the image's declared size): a bad frame raises here, before it can
        wait for anything. What passes is processed by :meth:`process_frame`, unless a
        newer frame replaces it first (the camera socket's shell keeps only the newest)."""
        seq, t_camera, jpeg = decode_frame(data)
        t_capture = clock.to_local(t_camera) if clock is not None else t_camera
        ahead = t_capture - self.clock()
        # The offset estimate may be off by up to its uncertainty (half a round trip it
        # trusted): a reply slowed by a loaded machine once made frames captured just
        # now look 0.54 s ahead, and the camera was dropped.
        unsure = 0.0 if clock is None or clock.uncertainty_s is None else clock.uncertainty_s
        if ahead > MAX_CAPTURE_AHEAD_S + unsure:
            raise WireError(
                f"the frame was captured {ahead:.2f} s in the server's future (the clock "
                f"estimate is sure to {unsure:.3f} s): the camera's clock is off and not "
                "synchronized (a camera must answer clock-sync requests)"
            )
        declared_size(jpeg)
        return AdmittedFrame(seq, t_capture, jpeg)

    async def process_frame(self, frame: AdmittedFrame, source: int = 0, use: bool = True) -> None:
        """An admitted frame: decoded, localized, each UGV's command sent, then the live
        world looked at."""
        # The processing time counts from here, as it did before frames could wait in
        # the newest-frame slot: what a frame waited there is the superseded count's.
        t_recv = time.perf_counter()
        seq, t_capture, jpeg = frame.seq, frame.t_capture, frame.jpeg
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
            workspace = self._workspace()
            for link in self.ugvs.values():
                link.use_workspace(workspace, self.clock(), keep_pose=False)
        self.metrics.frames.inc()
        self.last_frame = time.monotonic()
        self.frame_shape = (int(image.shape[0]), int(image.shape[1]))
        links = list(self.ugvs.values())  # a snapshot: a UGV may leave meanwhile
        seen = locate_fleet(links, image, self.geometry)  # every marker, in one pass
        tell_peers(links, seen)  # where this frame shows the others, for each one's guard
        sent = [
            link
            for link in links
            if self._drive(link, image, seq, t_capture, t_recv, source, seen[link.ugv_id])
        ]
        self.metrics.processing.observe(time.perf_counter() - t_recv)
        # The commands are out before the live world is looked at: its re-solve takes
        # tens of ms, on a worker thread, while acknowledgements and other peers go on.
        tell_peers(links)
        if sent:
            # The re-solves go on by themselves, and the next frame is read meanwhile (a
            # UGV whose job is still out skips the live world of that frame: newest wins).
            # One UGV's is awaited a while, so that its next command steers by this
            # frame's field, but only so long: on a loaded machine the world worker (at
            # a lower priority) is starved, and waiting for it slowed the commands to
            # its pace (6 of 15 frames a second with two CPU burners, and ugv_lost at
            # each gap over 0.5 s). A late field is allowed for: each mover is swept by
            # how late re-solves land (LiveWorld.lag_s).
            see = (
                self._see(sent[0], image, t_capture)
                if len(sent) == 1
                else self._see_fleet(sent, image, t_capture)
            )
            task = asyncio.create_task(see)
            self._world_tasks.add(task)
            task.add_done_callback(self._world_done)
            if len(sent) == 1:
                await asyncio.wait({task}, timeout=WORLD_WAIT_S)
        self.publish_telemetry(jpeg)  # after the command went out: never delays it
        self._record_frame(t_capture, jpeg)

    async def _decode_frame(self, jpeg: bytes) -> npt.NDArray[np.uint8]:
        """A camera frame's pixels. Once the workspace's size is known, a frame that
        declares another size is refused before any decoding, and a frame of the known
        size is small enough to decode here; before that, the frame may be as large as
        ``max_workspace_pixels``, so it is decoded on a worker thread."""
        if self.obstacles is not None and self.geometry is not None:
            # The common case, on every frame: one header read, inside decode_image (a
            # workspace's size is within the pixel cap already).
            expected = (self.geometry.width, self.geometry.height)
            return decode_image(jpeg, expected_size=expected)
        width, height = declared_size(jpeg)
        self._check_pixels((width, height), "camera frame")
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
        seen: Seen = None,
    ) -> bool:
        """The command for this frame, sent; False when the GSM dropped the frame, or
        the pose gate refused what it shows."""
        refused = link.gate.refused
        actions = link.on_frame(image, frame_seq, t_capture, self.clock(), source, seen)
        if link.gate.refused > refused:
            self.metrics.poses_refused.inc(link.gate.refused - refused)
        if link.camera_latency_s is not None:
            self.metrics.camera_latency.set(link.camera_latency_s)
        self._carry_out(link, actions)
        sent = [a.msg for a in actions if isinstance(a, Send)]
        for msg in sent:
            self.metrics.gain.set(msg.gain)
            link.record_processing(msg.seq, time.perf_counter() - t_recv)
        self._carry_out(link, link.tick(self.clock()))
        return bool(sent)  # nothing: the GSM dropped a stale or out-of-order frame

    async def _see(self, link: UGVLink, image: npt.NDArray[np.uint8], t_capture: float) -> None:
        """The live world in a frame whose command is out: the Navigator's world job,
        on a worker thread, and :meth:`Session.world_finished`. A frame whose job would
        find the previous one still out is only offered to the live model, which
        observes it with the next job."""
        nav = link.navigator
        work = nav.world_job(image, t_capture, self.clock())
        if work.offer is not None:
            # Not awaited: the world worker takes it before the job (its queue is FIFO),
            # and a frame whose job would find the last one out only waits for nothing.
            self._world_pool.submit(work.offer.run).add_done_callback(_log_failure)
        job = work.job
        if job is None:
            return
        try:
            result = await asyncio.get_running_loop().run_in_executor(self._world_pool, job.run)
        except BaseException:
            nav.world_abandoned()
            raise
        replans = nav.replans
        link.world_finished(result, self.clock())
        if nav.replans > replans:
            self.metrics.replans.inc(nav.replans - replans)
            self.metrics.replan.observe(nav.replan_log[-1][1] / 1000)

    async def _see_fleet(
        self, links: list[UGVLink], image: npt.NDArray[np.uint8], t_capture: float
    ) -> None:
        """:meth:`_see` for each UGV of a frame, one after the other in the fleet's
        order, as the simulation takes them: the world's one worker thread would run
        them in turn anyway, and each UGV's job then sees the results before it."""
        for link in links:
            try:
                await self._see(link, image, t_capture)
            except Exception:
                log.exception("the live-world job of UGV %r failed", link.ugv_id)

    async def world_settled(self) -> None:
        """Wait until the live-world jobs handed out so far have landed (a test that
        steps the runtime frame by frame; a shutdown)."""
        while self._world_tasks:
            await asyncio.gather(*list(self._world_tasks), return_exceptions=True)

    def _world_done(self, task: asyncio.Task[None]) -> None:
        self._world_tasks.discard(task)
        if not task.cancelled() and task.exception() is not None:
            log.error("a live-world job failed", exc_info=task.exception())

    def _drop_if_silent(self, link: UGVLink, now: float) -> None:
        """Give up on a UGV connection that acknowledges none of its commands: whatever
        holds it (a stalled reader, a wedged process), the UGV it claims to be is not
        being driven, and its socket should not hold commands for minutes."""
        limit = self.settings.ugv_ack_timeout_s
        silent = link.silent_s(now)
        if link.sender is not None and silent > limit:
            link.sender.drop(
                f"no acknowledgement for {silent:.1f} s (ISPACE_SERVER_UGV_ACK_TIMEOUT_S is "
                f"{limit:g} s): a UGV acknowledges every command",
                "no_ack",
            )
            link.silence_handled()  # dropped once; the endpoint now closes it

    def _offer(self, link: UGVLink, msg: CommandMsg) -> None:
        if link.sender is not None:
            # Newest wins: a command still unsent when the next frame's is ready is
            # worthless, so it is replaced rather than queued.
            link.sender.put_latest("cmd", encode_json(msg))
            self.metrics.commands.inc()

    async def watch_links(self, timeout_s: float = FRAME_TIMEOUT_S) -> None:
        """Four times per ``timeout_s``: store the samples whose acknowledgement never
        came, complete ended runs, and declare the UGV lost when frames stop (the camera
        died or its link did)."""
        while True:
            await asyncio.sleep(timeout_s / 4)
            now = self.clock()
            for link in list(self.ugvs.values()):
                self._carry_out(link, link.tick(now))
                self._drop_if_silent(link, now)
            self._prune_links()
            silent_s = time.monotonic() - self.last_frame
            if silent_s > timeout_s:
                for link in self.ugvs.values():
                    link.frames_stopped(silent_s)
                self.publish_telemetry()  # dashboards still learn the state without frames

    # -- clocks ---------------------------------------------------------------------
    def sync_request(self) -> SyncMsg:
        return SyncMsg(t1=self.clock())

    def on_sync(self, reply: SyncMsg, clock: ClockSync) -> None:
        """A camera's answer to :meth:`sync_request`, into its connection's ``clock``."""
        if reply.t2 is None or reply.t3 is None:
            raise WireError("a clock-sync reply needs t2 and t3 (the camera's receive and send)")
        clock.add(reply.t1, reply.t2, reply.t3, self.clock())
        if clock.offset_s is not None:
            self.metrics.camera_clock_offset.set(clock.offset_s)

    def on_ack(self, link: UGVLink, ack: AckMsg) -> None:
        if not ack.accepted and ack.verdict != Verdict.UNSYNCED:
            self.metrics.rejected.inc()
        actions = link.on_ack(ack, self.clock())
        if link.rtt_s is not None:
            self.metrics.rtt.set(link.rtt_s)
        if link.loop_delay_s is not None:
            self.metrics.loop_delay.set(link.loop_delay_s)
        self._carry_out(link, actions)


WORLD_NICE = 10
# How long a frame waits for one UGV's live-world job before the next frame is read:
# the re-solves take 10-40 ms (bench/replan.py), a frame comes every 67 ms.
WORLD_WAIT_S = 0.05


def _log_failure(future: Future[None]) -> None:
    if not future.cancelled() and future.exception() is not None:
        log.error("a live-world offer failed", exc_info=future.exception())


def _lower_priority() -> None:
    """Run this thread at a lower priority (Linux schedules threads one by one)."""
    with contextlib.suppress(AttributeError, OSError):  # not Linux, or not allowed
        os.setpriority(os.PRIO_PROCESS, threading.get_native_id(), WORLD_NICE)
