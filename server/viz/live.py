"""The live Foxglove view: the SDK's WebSocket server (``foxglove.websocket.v1``) and
what the runtime publishes on it, once per frame after the frame's commands are out.

It must never slow the control loop, so it costs in proportion to what is watched: a
message is built only for a channel someone subscribes to (the SDK knows), a message
that did not change is not sent again, and the heavy ones are throttled: the grids
(the map, each UGV's field) only when they change and at most every
``GRID_PERIOD_S``, the status at the dashboard's rate. The grids are built on a thread
of their own; the SDK encodes and sends on its own threads (Rust), so logging a message
is a copy into its queue; a slow client loses its oldest messages there, never the
loop's time. A client that subscribes is sent the newest map, field and path at the
next frame (the protocol keeps no latched message).
"""

from __future__ import annotations

import logging
import threading
import time
from collections.abc import Sequence
from concurrent.futures import ThreadPoolExecutor
from typing import TYPE_CHECKING, Any

import foxglove
from foxglove.messages import (
    CompressedImage,
    FrameTransform,
    Grid,
    PoseInFrame,
    PosesInFrame,
    SceneUpdate,
)
from foxglove.websocket import ServerListener

from server.planning.hpf import HarmonicPlan
from server.viz import messages as fm
from server.viz.channels import Topics
from server.viz.gate import FoxgloveGate, is_loopback, private_loopback
from shared.errors import InvalidParameter

if TYPE_CHECKING:
    from server.status import UGVView, View

log = logging.getLogger("ispace.foxglove")
GRID_PERIOD_S = 0.5  # a grid is ~1 MB at 320 x 240: at most twice a second
ERROR_LOG_PERIOD_S = 10.0


class _Listener(ServerListener):
    """The SDK's server callbacks (on its thread): remembers which topics a client
    just subscribed to, so that their newest message is sent again for it. (The
    protocol class gives the other callbacks, which the SDK calls too, as no-ops.)"""

    def __init__(self) -> None:
        self.fresh: set[str] = set()
        self.lock = threading.Lock()

    def on_subscribe(self, client: Any, channel: Any) -> None:
        with self.lock:
            self.fresh.add(str(channel.topic))

    def take(self) -> set[str]:
        with self.lock:
            fresh, self.fresh = self.fresh, set()
        return fresh


class FoxglovePublisher:
    """Our runtime's state on a Foxglove WebSocket server (see the module docstring)."""

    def __init__(
        self,
        host: str,
        port: int,
        status_hz: float = 2.0,
        token: str = "",
        origins: Sequence[str] = (),
        public: bool = False,
        server_port: int | None = None,
    ) -> None:
        """The SDK's server on a private loopback address, and the gate
        (:mod:`server.viz.gate`) on ``host:port``, which relays only a viewer with the
        ``token`` and, from a browser, an Origin of the server's own (``server_port``
        and ``port``) or one of ``origins`` (an empty token lets no one in). On a
        ``host`` reachable from other machines only with ``public``: the port shows the
        camera and the true poses."""
        if not is_loopback(host) and not public:
            raise InvalidParameter(
                f"--foxglove-port on --host {host} would show the camera and the true poses "
                "to the network: add --foxglove-public (ISPACE_SERVER_FOXGLOVE_PUBLIC=true) "
                "to allow it, or serve on a loopback host behind a tunnel"
            )
        self.context = foxglove.Context()
        self.topics = Topics(self.context)
        self._listener = _Listener()
        backend = private_loopback()
        try:
            self.server = foxglove.start_server(
                name="ispace-nav",
                host=backend,
                port=0,
                context=self.context,
                server_listener=self._listener,
            )
        except RuntimeError as err:  # the SDK's FoxgloveError
            raise InvalidParameter(f"cannot start the Foxglove server ({err})") from None
        try:
            self.gate = FoxgloveGate(
                host, port, (backend, int(self.server.port)), token, origins, server_port
            )
        except BaseException:
            self.server.stop()
            raise
        self.status_period_s = 1.0 / status_hz
        # One thread builds the grids, in turn (at most one per grid topic per period).
        self._grids = ThreadPoolExecutor(1, "ispace-foxglove-grids")
        self._last: dict[str, object] = {}  # per topic, what its last message showed
        self._grid_at: dict[str, float] = {}  # when each grid was last sent
        self._status_at = float("-inf")
        self._error_at = float("-inf")
        for topic, kind in (
            (fm.CAMERA_TOPIC, CompressedImage),
            (fm.MAP_TOPIC, Grid),
            (fm.TF_TOPIC, FrameTransform),
        ):
            self.topics.channel(topic, kind)  # advertised at once, before any data
        self.topics.channel(fm.STATUS_TOPIC, fm.STATUS_SCHEMA)

    @property
    def port(self) -> int:
        """The port viewers connect to (the one asked for, or the free one 0 found):
        the gate's; the SDK's own is private."""
        return self.gate.port

    def close(self) -> None:
        self._grids.shutdown(wait=True, cancel_futures=True)
        self.gate.close()
        self.server.stop()
        self.topics.close()

    # -- publishing -------------------------------------------------------------------
    def publish(self, view: View, jpeg: bytes | None = None) -> None:
        """Offer the server's newest state (after a frame's commands are out); a
        failure is logged (once per ``ERROR_LOG_PERIOD_S``), never raised into the loop."""
        try:
            self._publish(view, jpeg)
        except Exception:
            now = time.monotonic()
            if now - self._error_at >= ERROR_LOG_PERIOD_S:
                self._error_at = now
                log.exception("the Foxglove publisher failed (the control loop goes on)")

    def _publish(self, view: View, jpeg: bytes | None) -> None:
        now = view.status.t
        fresh = self._listener.take()
        topics = self.topics
        if jpeg is not None and topics.wanted(fm.CAMERA_TOPIC, CompressedImage):
            topics.log(fm.CAMERA_TOPIC, fm.compressed_image(jpeg, now), now)
        self._map(view, now, fresh)
        for ugv in view.ugvs:
            self._ugv(ugv, now, fresh)
        due = now - self._status_at >= self.status_period_s or fm.STATUS_TOPIC in fresh
        if due and topics.wanted(fm.STATUS_TOPIC, fm.STATUS_SCHEMA):
            self._status_at = now
            status = view.status.model_dump(exclude={"type"})
            topics.log_json(fm.STATUS_TOPIC, fm.STATUS_SCHEMA, status, now)

    def _changed(self, topic: str, shows: object, fresh: set[str], by_value: bool = False) -> bool:
        """Whether ``topic`` should be sent what ``shows`` now: it changed since the
        last message (compared by identity: the server makes new objects; ``by_value``
        for small values rebuilt with each snapshot), or a client just subscribed.
        Marks it sent."""
        last = self._last.get(topic, _NOTHING)
        if topic not in fresh and (last == shows if by_value else last is shows):
            return False
        self._last[topic] = shows
        return True

    def _grid_due(self, topic: str, shows: object, now: float, fresh: set[str]) -> bool:
        """:meth:`_changed` for a grid, at most every ``GRID_PERIOD_S`` (a grid that
        changed meanwhile is sent when the period is up)."""
        if topic not in fresh and now - self._grid_at.get(topic, float("-inf")) < GRID_PERIOD_S:
            return False
        if not self.topics.wanted(topic, Grid) or not self._changed(topic, shows, fresh):
            return False
        self._grid_at[topic] = now
        return True

    def _map(self, view: View, now: float, fresh: set[str]) -> None:
        obstacles = view.obstacles
        if obstacles is not None and self._grid_due(fm.MAP_TOPIC, obstacles, now, fresh):
            arrays = (obstacles.obstacles, obstacles.free, obstacles.geometry.resolution_m)
            self._off_loop(fm.MAP_TOPIC, fm.map_grid, arrays, now)

    def _advertise(self, ugv: str) -> None:
        """All of a UGV's channels, at once when it is first seen, so that a client can
        subscribe to its field before it has a plan."""
        for name, kind in UGV_CHANNELS:
            self.topics.channel(fm.ugv_topic(ugv, name), kind)

    def _ugv(self, view: UGVView, now: float, fresh: set[str]) -> None:
        topics, status = self.topics, view.status
        ugv = status.id
        self._advertise(ugv)
        pose = view.pose
        if pose is not None:
            self._pose(
                fm.ugv_topic(ugv, fm.POSE),
                fm.ugv_frame(ugv),
                pose,
                pose.x,
                pose.y,
                pose.theta,
                now,
                fresh,
            )
        truth = status.true_pose
        if truth is not None:
            self._pose(
                fm.ugv_topic(ugv, fm.TRUE_POSE),
                fm.truth_frame(ugv),
                truth,
                truth.x,
                truth.y,
                truth.theta,
                now,
                fresh,
                by_value=True,
            )
        self._command(view, now, fresh)
        ref, g = status.reference, status.goal
        reference = None if ref is None else (ref.x, ref.y)
        goal = None if g is None else (g.x, g.y)
        topic = fm.ugv_topic(ugv, fm.REFERENCE)
        shows = (reference, goal)
        if topics.wanted(topic, SceneUpdate) and (
            topic in fresh or self._last.get(topic, _NOTHING) != shows
        ):
            self._last[topic] = shows
            topics.log(topic, fm.reference_scene(ugv, reference, goal, now), now)
        path = view.path
        topic = fm.ugv_topic(ugv, fm.IDEAL_PATH)
        wanted = path is not None and topics.wanted(topic, PosesInFrame)
        if wanted and path is not None and self._changed(topic, path, fresh):
            topics.log(topic, fm.ideal_path(path, now), now)
        plan = view.plan
        topic = fm.ugv_topic(ugv, fm.FIELD)
        if isinstance(plan, HarmonicPlan) and self._grid_due(topic, plan, now, fresh):
            field = plan.field  # frozen arrays: safe to read on another thread
            arrays = (field.log_u, field.directions, plan.geometry.resolution_m)
            self._off_loop(topic, fm.field_grid, arrays, now)

    def _off_loop(self, topic: str, build: Any, args: tuple[Any, ...], now: float) -> None:
        """Build a grid (about 1 MB, a few ms) and log it on the grid thread, off the
        event loop: the next frame does not wait for it."""

        def job() -> None:
            try:
                self.topics.log(topic, build(*args, now), now)
            except Exception:
                log.exception("a Foxglove grid could not be built")

        self._grids.submit(job)

    def _pose(
        self,
        topic: str,
        frame: str,
        shows: object,
        x: float,
        y: float,
        theta: float,
        now: float,
        fresh: set[str],
        by_value: bool = False,
    ) -> None:
        """A pose that changed, as a PoseInFrame on ``topic`` and as the transform of
        ``frame`` in the tree."""
        wanted = self.topics.wanted(topic, PoseInFrame)
        wanted = self.topics.wanted(fm.TF_TOPIC, FrameTransform) or wanted
        if wanted and self._changed(topic, shows, fresh, by_value):
            self.topics.log(topic, fm.pose_in_frame(x, y, theta, now), now)
            self.topics.log(fm.TF_TOPIC, fm.frame_transform(frame, x, y, theta, now), now)

    def _command(self, view: UGVView, now: float, fresh: set[str]) -> None:
        """The newest command and the delays the session knows at the time."""
        status = view.status
        cmd = status.last_command
        if cmd is None:
            return
        topics, ugv = self.topics, status.id
        topic = fm.ugv_topic(ugv, fm.COMMAND)
        if topics.wanted(topic, fm.COMMAND_SCHEMA) and self._changed(topic, cmd, fresh):
            message = fm.command_json(
                cmd.seq, cmd.linear_x, cmd.angular_z, cmd.gain, cmd.t_sent, cmd.t_capture
            )
            topics.log_json(topic, fm.COMMAND_SCHEMA, message, cmd.t_sent)
        topic = fm.ugv_topic(ugv, fm.DELAYS)
        if topics.wanted(topic, fm.DELAYS_SCHEMA) and self._changed(topic, cmd, fresh):
            message = fm.delays_json(
                status.loop_delay_s,
                status.rtt_s,
                status.camera_latency_s,
                view.processing_s,
                status.state,
            )
            topics.log_json(topic, fm.DELAYS_SCHEMA, message, now)


_NOTHING = object()
UGV_CHANNELS: tuple[tuple[str, type | dict[str, Any]], ...] = (
    (fm.POSE, PoseInFrame),
    (fm.TRUE_POSE, PoseInFrame),
    (fm.COMMAND, fm.COMMAND_SCHEMA),
    (fm.DELAYS, fm.DELAYS_SCHEMA),
    (fm.REFERENCE, SceneUpdate),
    (fm.IDEAL_PATH, PosesInFrame),
    (fm.FIELD, Grid),
)
