"""``ispace camera``: the overhead camera as a process, simulated or real.

Simulated (the default), it follows the true pose of each UGV it is given (each UGV's
own truth endpoint, ``--ugv-truth``, one task each), renders them all at 15 fps and
sends each frame to the server. A scenario's movers move in real time, from the
camera's start (or ``scenario_epoch``). With ``--source`` (a webcam, a video file or a
stream, :mod:`camera_sim.source`) it sends that source's frames instead, each
rectified to the top-down workspace image with ``--calibration``
(:mod:`camera_sim.calibration`); nothing is rendered and no truth is followed.

Either way one loop sends the frames (:meth:`CameraProcess._stream_to`, fed by a
:class:`RenderFeed` or a :class:`SourceFeed`) and answers the server's clock-sync
requests. The newest frame wins: while a send is still in flight, new frames are
dropped, never queued. Both links reconnect with backoff, except when the server
refuses the token: no retry can cure that, so the camera stops with the reason. A video
file that is not looped ends the process (status 0) after its last frame.
``save_empty_frame`` writes the scene's empty workspace, as this camera sees it, to a
file (``ispace camera --save-frame PATH``); with a source, the source's first frame.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any, Protocol

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, NoDecode, SettingsConfigDict
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus, WebSocketException

from camera_sim.calibration import Calibration, load_calibration
from camera_sim.camera import Camera, CameraParams
from camera_sim.scene_files import scenario_file
from camera_sim.scenes import (
    DEFAULT_SCENE,
    Pose,
    Scene,
    scene_by_name,
    scene_from_scenario,
    user_workspace,
)
from camera_sim.source import FrameReader, OpenedSource, open_source, settled_frame
from shared.errors import InvalidParameter, IspaceError, UnreadableInput
from shared.files import read_input
from shared.images import decode_image
from shared.limits import MAX_WORKSPACE_PIXELS
from shared.scenario import load_scenario
from shared.startup import close_refused_for_good, handshake_refused_for_good, websocket_base
from shared.tasks import cancel_and_wait, run_until_interrupted, until_first_ends
from shared.wire import PoseMsg, SyncMsg, decode_json, encode_frame, encode_json

log = logging.getLogger("ispace.camera")


class CameraSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="ISPACE_CAMERA_", extra="ignore")

    server: str = "ws://127.0.0.1:8000"
    # One truth endpoint per UGV; in the environment, a comma-separated list.
    ugv_truth: Annotated[list[str], NoDecode] = Field(
        default_factory=lambda: ["ws://127.0.0.1:8001"]
    )
    token: str = Field("", validation_alias=AliasChoices("ISPACE_TOKEN", "ISPACE_CAMERA_TOKEN"))
    scene: str = DEFAULT_SCENE
    workspace: Path | None = None
    scenario: Path | None = None
    scenario_epoch: float | None = Field(
        None,
        description="the wall-clock time (Unix seconds) that is t = 0 of the scenario's "
        "movers; default: when the camera starts",
    )
    fps: float | None = Field(
        None,
        gt=0,
        le=120,
        description="frames a second: of the simulated camera (default 15), or the pace "
        "a video file plays at (default its own)",
    )
    seed: int = 0
    clock_offset_s: float = Field(
        0.0, description="simulate a camera clock this far ahead of the server's (s)"
    )
    source: str | None = Field(
        None,
        description="a real camera instead of the simulated one: a device index (0), a "
        "video file or a stream URL",
    )
    calibration: Path | None = Field(
        None, description="the calibration file that rectifies the source's frames"
    )
    loop: bool = Field(False, description="play a video file over and over")
    capture_size: Annotated[tuple[int, int] | None, NoDecode] = Field(
        None, description="(width, height) to ask a device or stream for, such as 1280x720"
    )

    @field_validator("server")
    @classmethod
    def _server_base(cls, value: str) -> str:
        return websocket_base(value, "--server")

    @field_validator("ugv_truth", mode="before")
    @classmethod
    def _truth_bases(cls, value: Any) -> list[str]:
        items = value.split(",") if isinstance(value, str) else list(value)
        bases: list[str] = []
        for item in items:
            if not isinstance(item, str):
                raise InvalidParameter(f"--ugv-truth: {item!r} is not a URL")
            if item.strip():
                base = websocket_base(item, "--ugv-truth")
                if base not in bases:
                    bases.append(base)
        if not bases:
            raise InvalidParameter("--ugv-truth: no truth endpoint given (ws://HOST:PORT)")
        return bases

    @field_validator("capture_size", mode="before")
    @classmethod
    def _size(cls, value: Any) -> Any:
        if isinstance(value, str):
            parts = value.lower().replace("x", ",").split(",")
            try:
                return tuple(int(p) for p in parts)
            except ValueError:
                raise InvalidParameter(
                    f"capture size {value!r} is not WIDTHxHEIGHT, such as 1280x720"
                ) from None
        return value

    @field_validator("capture_size")
    @classmethod
    def _size_range(cls, value: tuple[int, int] | None) -> tuple[int, int] | None:
        if value is not None and not all(16 <= side <= 8192 for side in value):
            raise InvalidParameter(f"capture size {value} must be 16 to 8192 px a side")
        return value

    @property
    def frame_rate(self) -> float:
        """The simulated camera's frame rate."""
        return self.fps if self.fps is not None else DEFAULT_FPS


DEFAULT_FPS = 15.0
RECONNECT_S = 0.5
MAX_WORKSPACE_FILE_BYTES = 64 * 1024 * 1024
FRAME_SUFFIXES = {".png": ".png", ".jpg": ".jpg", ".jpeg": ".jpg"}


def load_scene(settings: CameraSettings) -> Scene:
    if settings.scenario is not None:
        # A name as well as a file (ISPACE_CAMERA_SCENARIO=patrol), as --scenario takes.
        return scene_from_scenario(load_scenario(scenario_file(settings.scenario)))
    if settings.workspace is None:
        return scene_by_name(settings.scene)
    image = decode_image(read_input(settings.workspace, "an image", MAX_WORKSPACE_FILE_BYTES))
    return user_workspace(
        settings.workspace.stem, image, None, (4.0, 3.0), (0.3, 0.3, 0.0), (3.7, 2.7)
    )


def open_real_camera(settings: CameraSettings) -> tuple[OpenedSource, Calibration | None]:
    """The source (opened, its first frame read) and its calibration, checked against
    each other; InvalidParameter or UnreadableInput saying what is wrong."""
    assert settings.source is not None
    calibration = None if settings.calibration is None else load_calibration(settings.calibration)
    opened = open_source(settings.source, settings.capture_size)
    expected = None if calibration is None else calibration.camera_pixels
    if expected is not None and opened.size != tuple(expected):
        opened.capture.release()
        (w, h), (cw, ch) = opened.size, expected
        raise InvalidParameter(
            f"--source {settings.source} gives {w} x {h} px frames, but "
            f"{settings.calibration} was made for {cw} x {ch} px: calibrate again "
            "at this size, or ask the camera for that size (--capture-size)"
        )
    return opened, calibration


def _check_sent_as_they_are(settings: CameraSettings, opened: OpenedSource) -> None:
    """Frames sent without a calibration go to the server as they are: refuse a size
    the server would refuse, frame after frame (its default pixel cap)."""
    width, height = opened.size
    if width * height > MAX_WORKSPACE_PIXELS:
        opened.capture.release()
        raise InvalidParameter(
            f"--source {settings.source} gives {width} x {height} px frames, and without "
            f"--calibration they go to the server as they are: it plans on at most "
            f"{MAX_WORKSPACE_PIXELS} px by default (ISPACE_SERVER_MAX_WORKSPACE_PIXELS). "
            "Rectify them to a smaller image with --calibration (docs/camera.md), or ask "
            "the camera for a smaller --capture-size"
        )


def save_empty_frame(settings: CameraSettings, path: Path) -> tuple[int, int]:
    """Write the empty workspace (no UGV in view) as this camera sees it, to ``path``
    (PNG or JPEG, by its suffix): the image to upload as the workspace. With a source,
    a snapshot of it (a webcam's after 1.5 s, once its exposure has settled), rectified
    when there is a calibration (without one: the snapshot to calibrate from). Returns
    the image's (width, height) in pixels."""
    suffix = FRAME_SUFFIXES.get(path.suffix.lower())
    if suffix is None:
        raise InvalidParameter(f"--save-frame: {path} must end in .png, .jpg or .jpeg")
    if settings.source is not None:
        opened, calibration = open_real_camera(settings)
        try:
            snapshot = settled_frame(opened)
        finally:
            opened.capture.release()
        image = snapshot if calibration is None else calibration.rectify(snapshot)
    else:
        image = Camera(load_scene(settings), seed=settings.seed).empty_frame()
    ok, data = cv2.imencode(suffix, image)
    if not ok:
        raise InvalidParameter(f"--save-frame: the frame could not be encoded as {suffix}")
    try:
        path.write_bytes(data.tobytes())
    except OSError as exc:
        raise UnreadableInput(f"{path}: cannot be written ({exc.strerror or exc})") from exc
    height, width = image.shape[:2]
    return width, height


class SourceEnded(Exception):
    """A video file played to its end: the camera's work is done (not an error)."""


class FrameFeed(Protocol):
    """What the streaming loop sends: :meth:`tick` waits for the next frame's time and
    says whether there is one to send; :meth:`capture` then makes it. A frame that
    finds the previous send still in flight is dropped without being made."""

    def start(self) -> None: ...

    async def tick(self) -> bool: ...

    async def capture(self) -> tuple[float, bytes]: ...

    def close(self) -> None: ...


class RenderFeed:
    """The simulated camera: every 1/fps s, a frame of the UGVs it follows (none
    followed: nothing to send), on the camera's clock."""

    def __init__(self, process: CameraProcess, camera: Camera) -> None:
        self.process = process
        self.camera = camera
        self.period = 1.0 / process.settings.frame_rate
        self.next_tick = time.monotonic()

    def start(self) -> None:
        self.next_tick = time.monotonic()

    async def tick(self) -> bool:
        self.next_tick += self.period
        now = time.monotonic()
        if self.next_tick < now:
            # Behind (a busy machine): skip the ticks missed, as a real camera drops
            # frames, rather than render them back to back and starve the loop.
            self.next_tick = now
        await asyncio.sleep(self.next_tick - now)
        return bool(self.process.truths)

    async def capture(self) -> tuple[float, bytes]:
        t_capture = self.process.clock()
        ugvs = self.process.ugvs()
        # Off the event loop (a frame with movers takes tens of ms on a busy core): the
        # truth followers and the clock-sync answers wait for nothing meanwhile, so the
        # poses drawn are the newest, never a backlog of old ones.
        jpeg = await asyncio.to_thread(
            self.camera.jpeg_ugvs, ugvs, time.time() - self.process.epoch
        )
        return t_capture, jpeg

    def close(self) -> None:
        pass


class SourceFeed:
    """A real camera's frames, each as soon as the source delivers it (the newest one
    only), rectified with the calibration when there is one. The source starts being
    read when the first connection to the server is up, so that a video file plays to
    the server from its start."""

    def __init__(
        self, process: CameraProcess, opened: OpenedSource, calibration: Calibration | None
    ) -> None:
        self.process = process
        self.opened = opened
        self.calibration = calibration
        self.quality = CameraParams().jpeg_quality
        self.reader: FrameReader | None = None
        self.event = asyncio.Event()
        self.last = 0
        self.pending: npt.NDArray[np.uint8] | None = None
        self.pending_t = 0.0

    def start(self) -> None:
        if self.reader is not None:
            return
        loop = asyncio.get_running_loop()

        def wake() -> None:  # on the reader's thread
            with contextlib.suppress(RuntimeError):  # the loop is gone: shutting down
                loop.call_soon_threadsafe(self.event.set)

        settings = self.process.settings
        self.reader = FrameReader(
            self.opened,
            fps=settings.fps,
            loop=settings.loop,
            clock=self.process.clock,
            on_frame=wake,
            capture_size=settings.capture_size,
        )
        self.reader.start()

    async def tick(self) -> bool:
        reader = self.reader
        assert reader is not None, "start() first"
        while True:
            self.event.clear()
            frame = reader.newest(self.last)
            if frame is not None:
                self.last = frame.index
                self.pending, self.pending_t = frame.image, frame.t_capture
                return True
            if reader.ended:
                raise SourceEnded(
                    f"the source {self.opened.spec.text} ended after {reader.read} frames"
                )
            await self.event.wait()

    async def capture(self) -> tuple[float, bytes]:
        image = self.pending
        assert image is not None, "tick() first"
        # Off the event loop (a large frame takes milliseconds): clock-sync answers wait
        # for nothing.
        return self.pending_t, await asyncio.to_thread(self._encode, image)

    def _encode(self, image: npt.NDArray[np.uint8]) -> bytes:
        if self.calibration is not None:
            image = self.calibration.rectify(image)
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return bytes(data.tobytes())

    def close(self) -> None:
        if self.reader is not None:
            self.reader.close()
        else:
            self.opened.capture.release()


class CameraProcess:
    def __init__(self, settings: CameraSettings) -> None:
        self.settings = settings
        # The movers' clock: scenario time 0 is this wall-clock instant.
        self.epoch = settings.scenario_epoch if settings.scenario_epoch is not None else time.time()
        # The newest true pose from each truth endpoint that is connected.
        self.truths: dict[str, PoseMsg] = {}
        self.sent = 0
        self.dropped = 0
        self.feed: FrameFeed
        if settings.source is not None:
            opened, calibration = open_real_camera(settings)
            if calibration is None:
                _check_sent_as_they_are(settings, opened)
            self.feed = SourceFeed(self, opened, calibration)
        else:
            self.camera = Camera(load_scene(settings), seed=settings.seed)
            self.feed = RenderFeed(self, self.camera)

    def ugvs(self) -> Sequence[tuple[Pose, int | None]]:
        """Every UGV followed, as ``Camera.frame_ugvs`` takes them: (pose, marker)."""
        return [((m.x, m.y, m.theta), m.marker) for m in self.truths.values()]

    async def follow_truth(self, url: str) -> None:
        """Keep the newest true pose from one UGV's truth endpoint in ``truths``; while
        it is not connected, that UGV is out of the picture."""
        while True:
            try:
                async with connect(
                    url, proxy=None, compression=None, open_timeout=5, close_timeout=1
                ) as ws:
                    try:
                        async for raw in ws:
                            try:
                                msg = decode_json(raw)
                            except IspaceError:
                                continue
                            if isinstance(msg, PoseMsg):
                                self.truths[url] = msg
                    except ConnectionClosed:
                        pass  # reconnect
                    finally:
                        self.truths.pop(url, None)  # no truth, no UGV we can draw
            except (WebSocketException, OSError, TimeoutError) as exc:
                self.truths.pop(url, None)
                log.warning("cannot reach the UGV truth endpoint %s (%s); retrying", url, exc)
                await asyncio.sleep(RECONNECT_S)

    async def stream(self) -> None:
        """Stream to the server, reconnecting, until the token is refused (raised) or a
        video file ends (``SourceEnded``). ``async with``, not ``async for ws in
        connect(...)``: the connection is closed by this task, whatever ends it."""
        uri = f"{self.settings.server.rstrip('/')}/ws/camera"
        headers = {"Authorization": f"Bearer {self.settings.token}"}
        while True:
            try:
                async with connect(
                    uri,
                    additional_headers=headers,
                    proxy=None,
                    compression=None,
                    open_timeout=5,
                    close_timeout=1,
                    max_size=2**16,
                ) as ws:
                    log.info("streaming to %s", uri)
                    try:
                        await self._stream_to(ws)
                    except ConnectionClosed as closed:
                        if closed.rcvd is not None and close_refused_for_good(
                            closed.rcvd.code, closed.rcvd.reason
                        ):
                            raise token_refused(uri, closed.rcvd.reason) from None
                        log.warning("server link closed (%s); reconnecting", closed)
            except (WebSocketException, OSError, TimeoutError) as exc:
                if isinstance(exc, InvalidStatus) and handshake_refused_for_good(
                    exc.response.status_code
                ):
                    raise token_refused(uri, str(exc)) from None
                log.warning("cannot reach the server (%s); retrying", exc)
                await asyncio.sleep(RECONNECT_S)

    async def _stream_to(self, ws: ClientConnection) -> None:
        """Send the feed's frames on one connection until it closes (ConnectionClosed)
        or a video file ends (SourceEnded, once the last frame is out). Its tasks (the
        frame in flight, the sync answers) end with it: one left pending was finalized
        after the loop had closed, with a traceback."""
        seq = 0
        in_flight: asyncio.Task[None] | None = None
        drain = asyncio.create_task(self._drain(ws))
        self.feed.start()
        try:
            while True:
                try:
                    ready = await self.feed.tick()
                except SourceEnded:
                    if in_flight is not None:
                        await in_flight  # the last frame goes out before the link closes
                    raise
                if drain.done():
                    drain.result()  # re-raises ConnectionClosed
                if not ready:
                    continue
                if in_flight is not None and not in_flight.done():
                    self.dropped += 1  # back-pressure: this frame is dropped, not queued
                    continue
                if in_flight is not None:
                    in_flight.result()
                t_capture, jpeg = await self.feed.capture()
                seq += 1
                in_flight = asyncio.create_task(ws.send(encode_frame(seq, t_capture, jpeg)))
                self.sent += 1
        finally:
            await cancel_and_wait(in_flight, drain)

    def clock(self) -> float:
        """The camera's own clock, which need not agree with the server's."""
        return time.time() + self.settings.clock_offset_s

    async def _drain(self, ws: ClientConnection) -> None:
        """Answer the server's clock-sync requests; log its error messages."""
        quiet_until, unlogged = 0.0, 0  # at most a line a second, whatever the server sends
        async for raw in ws:
            t2 = self.clock()
            try:
                msg = decode_json(raw)
            except IspaceError as err:
                msg, text = None, f"an unreadable message ({err})"
            else:
                text = raw[:300] if isinstance(raw, str) else "<binary>"
            if isinstance(msg, SyncMsg) and msg.t2 is None:
                await ws.send(encode_json(SyncMsg(t1=msg.t1, t2=t2, t3=self.clock())))
                continue
            if time.monotonic() < quiet_until:
                unlogged += 1
                continue
            more = f" (and {unlogged} more messages)" if unlogged else ""
            log.warning("server: %s%s", text, more)
            quiet_until, unlogged = time.monotonic() + 1.0, 0

    async def run(self) -> None:
        try:
            if self.settings.source is not None:
                await self.stream()  # a real camera: no truth to follow
            else:
                # The truth followers end (cancelled, their connections closed) when the
                # stream does: the refused token's one line is all that is printed.
                followers = (self.follow_truth(url) for url in self.settings.ugv_truth)
                await until_first_ends(self.stream(), *followers)
        finally:
            self.feed.close()


def token_refused(uri: str, reason: str) -> InvalidParameter:
    """A refusal no retry can cure: the process ends with it (``ispace camera`` exits 2)."""
    return InvalidParameter(
        f"the server at {uri} refused this camera's token (ISPACE_TOKEN): {reason or 'no reason'}"
    )


def main(settings: CameraSettings, process: CameraProcess | None = None) -> None:
    """Run the camera until it is stopped, or until its video file has ended."""
    logging.basicConfig(level=logging.INFO, format="%(asctime)s camera %(message)s")
    camera = process or CameraProcess(settings)
    try:
        run_until_interrupted(camera.run())
    except SourceEnded as ended:
        log.info("%s; %d sent, %d dropped: done", ended, camera.sent, camera.dropped)
