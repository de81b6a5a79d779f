"""``ispace camera``: the simulated overhead camera as a process.

It follows the UGV's true pose (from the UGV's own truth endpoint), renders at 15 fps
and sends each frame to the server. A scenario's movers move in real time, from the
camera's start (or ``scenario_epoch``). The newest frame wins: while a send is still in
flight, new frames are dropped, never queued. Both links reconnect with backoff, except
when the server refuses the token: no retry can cure that, so the camera stops with the
reason. ``save_empty_frame`` writes the scene's empty workspace, as this camera sees it,
to a file (``ispace camera --save-frame PATH``).
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import time
from pathlib import Path

import cv2
from pydantic import AliasChoices, Field, field_validator
from pydantic_settings import BaseSettings, SettingsConfigDict
from websockets.asyncio.client import ClientConnection, connect
from websockets.exceptions import ConnectionClosed, InvalidStatus

from camera_sim.camera import Camera
from camera_sim.scenes import (
    DEFAULT_SCENE,
    Pose,
    Scene,
    scene_by_name,
    scene_from_scenario,
    user_workspace,
)
from shared.errors import InvalidParameter, IspaceError, UnreadableInput
from shared.files import read_input
from shared.images import decode_image
from shared.scenario import load_scenario
from shared.startup import close_refused_for_good, handshake_refused_for_good, websocket_base
from shared.wire import PoseMsg, SyncMsg, decode_json, encode_frame, encode_json

log = logging.getLogger("ispace.camera")


class CameraSettings(BaseSettings):
    model_config = SettingsConfigDict(env_prefix="ISPACE_CAMERA_", extra="ignore")

    server: str = "ws://127.0.0.1:8000"
    ugv_truth: str = "ws://127.0.0.1:8001"
    token: str = Field("", validation_alias=AliasChoices("ISPACE_TOKEN", "ISPACE_CAMERA_TOKEN"))
    scene: str = DEFAULT_SCENE
    workspace: Path | None = None
    scenario: Path | None = None
    scenario_epoch: float | None = Field(
        None,
        description="the wall-clock time (Unix seconds) that is t = 0 of the scenario's "
        "movers; default: when the camera starts",
    )
    fps: float = Field(15.0, gt=0, le=60)
    seed: int = 0
    clock_offset_s: float = Field(
        0.0, description="simulate a camera clock this far ahead of the server's (s)"
    )

    @field_validator("server")
    @classmethod
    def _server_base(cls, value: str) -> str:
        return websocket_base(value, "--server")

    @field_validator("ugv_truth")
    @classmethod
    def _truth_base(cls, value: str) -> str:
        return websocket_base(value, "--ugv-truth")


MAX_WORKSPACE_FILE_BYTES = 64 * 1024 * 1024
FRAME_SUFFIXES = {".png": ".png", ".jpg": ".jpg", ".jpeg": ".jpg"}


def load_scene(settings: CameraSettings) -> Scene:
    if settings.scenario is not None:
        return scene_from_scenario(load_scenario(settings.scenario))
    if settings.workspace is None:
        return scene_by_name(settings.scene)
    image = decode_image(read_input(settings.workspace, "an image", MAX_WORKSPACE_FILE_BYTES))
    return user_workspace(
        settings.workspace.stem, image, None, (4.0, 3.0), (0.3, 0.3, 0.0), (3.7, 2.7)
    )


def save_empty_frame(settings: CameraSettings, path: Path) -> tuple[int, int]:
    """Write the empty workspace (no UGV in view) as this camera sees it, to ``path``
    (PNG or JPEG, by its suffix): the image to upload as the workspace. Returns the
    image's (width, height) in pixels."""
    suffix = FRAME_SUFFIXES.get(path.suffix.lower())
    if suffix is None:
        raise InvalidParameter(f"--save-frame: {path} must end in .png, .jpg or .jpeg")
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


class CameraProcess:
    def __init__(self, settings: CameraSettings) -> None:
        self.settings = settings
        self.camera = Camera(load_scene(settings), seed=settings.seed)
        # The movers' clock: scenario time 0 is this wall-clock instant.
        self.epoch = settings.scenario_epoch if settings.scenario_epoch is not None else time.time()
        self.pose: Pose | None = None
        self.sent = 0
        self.dropped = 0

    async def follow_truth(self) -> None:
        while True:
            try:
                async for ws in connect(
                    self.settings.ugv_truth, proxy=None, compression=None, open_timeout=5
                ):
                    try:
                        async for raw in ws:
                            try:
                                msg = decode_json(raw)
                            except IspaceError:
                                continue
                            if isinstance(msg, PoseMsg):
                                self.pose = (msg.x, msg.y, msg.theta)
                    except ConnectionClosed:
                        self.pose = None  # no truth, no UGV in the picture we can draw
                        continue
            except (InvalidStatus, OSError, TimeoutError) as exc:
                log.warning("cannot reach the UGV's truth endpoint (%s); retrying", exc)
                await asyncio.sleep(0.5)

    async def stream(self) -> None:
        uri = f"{self.settings.server.rstrip('/')}/ws/camera"
        headers = {"Authorization": f"Bearer {self.settings.token}"}
        while True:
            try:
                async for ws in connect(
                    uri,
                    additional_headers=headers,
                    proxy=None,
                    compression=None,
                    open_timeout=5,
                    max_size=2**16,
                ):
                    log.info("streaming to %s", uri)
                    try:
                        await self._stream_to(ws)
                    except ConnectionClosed as closed:
                        if closed.rcvd is not None and close_refused_for_good(
                            closed.rcvd.code, closed.rcvd.reason
                        ):
                            raise token_refused(uri, closed.rcvd.reason) from None
                        log.warning("server link closed (%s); reconnecting", closed)
                        continue
            except (InvalidStatus, OSError, TimeoutError) as exc:
                if isinstance(exc, InvalidStatus) and handshake_refused_for_good(
                    exc.response.status_code
                ):
                    raise token_refused(uri, str(exc)) from None
                log.warning("cannot reach the server (%s); retrying", exc)
                await asyncio.sleep(0.5)

    async def _stream_to(self, ws: ClientConnection) -> None:
        period = 1.0 / self.settings.fps
        seq = 0
        in_flight: asyncio.Task[None] | None = None
        drain = asyncio.create_task(self._drain(ws))
        next_tick = time.monotonic()
        try:
            while True:
                next_tick += period
                await asyncio.sleep(max(0.0, next_tick - time.monotonic()))
                if drain.done():
                    drain.result()  # re-raises ConnectionClosed
                if self.pose is None:
                    continue
                if in_flight is not None and not in_flight.done():
                    self.dropped += 1  # back-pressure: this frame is dropped, not queued
                    continue
                if in_flight is not None:
                    in_flight.result()
                t_capture = self.clock()
                jpeg = self.camera.jpeg(self.pose, time.time() - self.epoch)
                seq += 1
                in_flight = asyncio.create_task(ws.send(encode_frame(seq, t_capture, jpeg)))
                self.sent += 1
        finally:
            drain.cancel()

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
        await asyncio.gather(self.follow_truth(), self.stream())


def token_refused(uri: str, reason: str) -> InvalidParameter:
    """A refusal no retry can cure: the process ends with it (``ispace camera`` exits 2)."""
    return InvalidParameter(
        f"the server at {uri} refused this camera's token (ISPACE_TOKEN): {reason or 'no reason'}"
    )


def main(settings: CameraSettings) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s camera %(message)s")
    with contextlib.suppress(KeyboardInterrupt):
        asyncio.run(CameraProcess(settings).run())
