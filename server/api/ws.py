"""WebSocket endpoints: camera frames in, UGV commands out and acknowledgements in,
telemetry out to dashboards."""

from __future__ import annotations

import asyncio
import contextlib
import itertools
import logging
import time
from collections.abc import Awaitable, Callable, Mapping
from typing import Any

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.api.deps import websocket_token_ok, websocket_token_presented
from server.api.errors import close_code_of
from server.errors import UGVBusy, Unauthorized
from server.peers import Outbox, PeerDropped
from server.runtime import AdmittedFrame, ServerRuntime
from server.telemetry import TelemetryClient
from shared.clock import ClockSync
from shared.errors import InvalidParameter, InvalidUGVId, IspaceError
from shared.ids import check_ugv_id
from shared.markers import check_marker
from shared.wire import AckMsg, ErrorMsg, SyncMsg, WireError, decode_json, encode_json

router = APIRouter()
# One line at INFO for each peer that connects, leaves, or is refused (ispace server
# sets the level); a token is never logged, only whether one was given.
log = logging.getLogger("ispace.server")
REFUSAL_LOG_PERIOD_S = 1.0  # a peer retrying in a loop gets a line a second, not a flood
POLICY_VIOLATION = 1008
UNSUPPORTED = 1003
FLUSH_BEFORE_CLOSE_S = 0.5
CLOSE_WAIT_S = 0.5  # a close frame to a peer that reads nothing would wait for ever
MAX_BAD_IN_A_ROW = 20
MAX_MESSAGES_PER_S = 200.0
# Clock sync with the camera: a burst at connect for a quick first estimate, then steady.
SYNC_BURST = 4
SYNC_BURST_PERIOD_S = 0.1
SYNC_PERIOD_S = 1.0
# Frames wait this long for the first sync reply, since until then their capture times
# are on the camera's clock; a camera that never answers is then taken to share ours.
CLOCK_SYNC_WAIT_S = 2.0


class Flood:
    """A token bucket: more than ``rate`` messages a second, sustained, is a flood."""

    def __init__(self, rate: float = MAX_MESSAGES_PER_S) -> None:
        self.rate = rate
        self.tokens = rate
        self.last = time.monotonic()

    def hit(self) -> bool:
        now = time.monotonic()
        self.tokens = min(self.rate, self.tokens + (now - self.last) * self.rate)
        self.last = now
        self.tokens -= 1.0
        return self.tokens < -self.rate


def _peer(ws: WebSocket) -> str:
    client = ws.client
    if client is None:
        return "an unknown address"
    host, port = client.host, client.port
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


class RefusalLog:
    """Refusals, logged at most once per ``REFUSAL_LOG_PERIOD_S`` for each (what, host):
    a client retrying a wrong token in a tight loop must not flood the log. The lines
    held back are counted in the next one."""

    def __init__(self, period_s: float = REFUSAL_LOG_PERIOD_S) -> None:
        self.period_s = period_s
        self._last: dict[tuple[str, str], float] = {}
        self._held: dict[tuple[str, str], int] = {}

    def refused(self, what: str, ws: WebSocket, why: str) -> None:
        host = ws.client.host if ws.client is not None else "?"
        key = (what, host)
        now = time.monotonic()
        if now - self._last.get(key, float("-inf")) < self.period_s:
            self._held[key] = self._held.get(key, 0) + 1
            return
        if len(self._last) > 1024:  # many hosts: forget the old ones, keep the bound
            self._last.clear()
            self._held.clear()
        self._last[key] = now
        held = self._held.pop(key, 0)
        more = f" (and {held} more refusals from that host)" if held else ""
        log.info("refused %s from %s: %s%s", what, _peer(ws), why, more)


REFUSALS = RefusalLog()


async def _refuse_token(ws: WebSocket, what: str, reason: str) -> None:
    """Close a peer without a valid token: :data:`WS_TOKEN_REFUSED` (4401), which the UGV
    and the camera take as final, with ``reason``; one log line (the token's value never
    appears in it)."""
    given = "a wrong token" if websocket_token_presented(ws) else "no token"
    REFUSALS.refused(what, ws, f"{given} (ISPACE_TOKEN)")
    await ws.accept()
    await ws.close(code=close_code_of(Unauthorized(reason)), reason=reason)


def _error(outbox: Outbox, err: IspaceError | str, code: str = "bad_message") -> None:
    """Offer an error reply; a peer that keeps sending rubbish gets a few a second."""
    message = str(err)[:1000]
    outbox.put_error(encode_json(ErrorMsg(code=getattr(err, "code", code), message=message)))


async def _close(ws: WebSocket, code: int, reason: str) -> None:
    """Close without waiting long: to a stalled peer the close frame cannot be sent
    either, and the connection is dropped when the endpoint returns."""
    with contextlib.suppress(Exception):
        await asyncio.wait_for(ws.close(code=code, reason=reason[:120]), CLOSE_WAIT_S)


class NewestFrame:
    """A one-slot mailbox between a camera socket's receiver and its processor."""

    def __init__(self) -> None:
        self._item: tuple[AdmittedFrame, bool] | None = None
        self._ready = asyncio.Event()

    def put(self, item: tuple[AdmittedFrame, bool]) -> bool:
        """Offer the newest frame; True when it replaced one not yet taken."""
        replaced = self._item is not None
        self._item = item
        self._ready.set()
        return replaced

    async def take(self) -> tuple[AdmittedFrame, bool]:
        await self._ready.wait()
        self._ready.clear()
        item, self._item = self._item, None
        assert item is not None
        return item


class BadMessage(Exception):
    """A message refused with a reason sent back to the client (connection kept)."""


# A handler returns False for a message that is fine but shows nothing of the stream's
# health (a clock-sync reply beside broken frames): it does not end a run of bad ones.
Handler = Callable[[Mapping[str, Any]], Awaitable[bool | None]]


async def _serve(ws: WebSocket, outbox: Outbox, handle: Handler, flood: Flood, what: str) -> None:
    """Receive until the client leaves; ``handle`` each message. A bad message gets an
    error reply (rate-limited); a flood, or too many bad messages in a row, closes the
    connection."""
    bad = 0
    try:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if flood.hit():
                await _close(ws, POLICY_VIOLATION, f"too many {what} per second")
                return
            try:
                if await handle(msg) is not False:
                    bad = 0
            except (BadMessage, IspaceError) as err:
                bad += 1
                _error(outbox, err if isinstance(err, IspaceError) else str(err))
            if bad >= MAX_BAD_IN_A_ROW:
                # The error replies first: buffered messages are read without a pause,
                # so the sender may not have had a turn yet.
                await outbox.flush(FLUSH_BEFORE_CLOSE_S)
                await _close(ws, UNSUPPORTED, f"{bad} bad {what} in a row")
                return
    except WebSocketDisconnect:
        return


async def _converse(
    ws: WebSocket,
    runtime: ServerRuntime,
    peer: str,
    outbox: Outbox,
    *others: Awaitable[None],
) -> None:
    """Run a peer's sender (``outbox.pump``) beside its receiver and any ``others``
    until one ends. A peer that does not take its messages within the outbox's
    deadline, or that the runtime gives up on, is closed (1008, with the reason) and
    counted in ``/metrics``."""
    tasks = [asyncio.ensure_future(outbox.pump()), *(asyncio.ensure_future(o) for o in others)]
    try:
        done, _ = await asyncio.wait(tasks, return_when=asyncio.FIRST_COMPLETED)
        failed = tasks[0] in done and not tasks[0].cancelled() and tasks[0].exception()
        if isinstance(failed, PeerDropped):
            runtime.metrics.peers_closed.labels(peer=peer, reason=failed.kind).inc()
            await _close(ws, POLICY_VIOLATION, str(failed))
    finally:
        outbox.close()
        for task in tasks:
            task.cancel()
        for task in tasks:
            with contextlib.suppress(asyncio.CancelledError, Exception):
                await task


def _outbox(runtime: ServerRuntime, ws: WebSocket) -> Outbox:
    return Outbox(ws, send_timeout_s=runtime.settings.peer_send_timeout_s)


@router.websocket("/ws/camera")
async def camera(ws: WebSocket) -> None:
    if not websocket_token_ok(ws):
        await _refuse_token(ws, "a camera", "a valid token is required")
        return
    runtime: ServerRuntime = ws.app.state.runtime
    await ws.accept()
    log.info("camera connected from %s", _peer(ws))
    outbox = _outbox(runtime, ws)
    clock = ClockSync()  # this camera's clock: each connection has its own
    source = runtime.new_camera_source()
    connected = time.monotonic()

    newest = NewestFrame()

    async def frame(msg: Mapping[str, Any]) -> bool:
        data = msg.get("bytes")
        if data is None:
            text = msg.get("text") or ""
            try:
                parsed = decode_json(text)
            except WireError as err:
                raise BadMessage(
                    f"camera frames are binary; text is for clock-sync replies only ({err})"
                ) from None
            if not isinstance(parsed, SyncMsg):
                raise BadMessage(
                    f"a camera sends binary frames and sync replies, not {parsed.type!r}"
                )
            runtime.on_sync(parsed, clock)
            return False
        synced = clock.offset_s is not None or time.monotonic() - connected > CLOCK_SYNC_WAIT_S
        try:
            admitted = runtime.admit_frame(data, clock)
        except IspaceError:
            runtime.metrics.bad_frames.inc()
            raise
        if newest.put((admitted, synced)):
            runtime.metrics.superseded_frames.inc()
        return True

    async def process() -> None:
        """Newest wins: while a frame is processed, the frames that arrive replace one
        another, and the next one processed is the newest. Without this a busy server
        fell behind the camera for good (frames 13 s old were steered by, on a loaded
        machine, while the UGV drove on)."""
        while True:
            admitted, synced = await newest.take()
            try:
                await runtime.process_frame(admitted, source, use=synced)
            except IspaceError as err:
                runtime.metrics.bad_frames.inc()
                _error(outbox, err)
            except Exception:
                # Not the frame's fault: said here, since the conversation that this
                # ends swallows what its tasks raise.
                log.exception("processing camera frame %d failed", admitted.seq)
                raise

    async def sync() -> None:
        for i in itertools.count():
            outbox.put(encode_json(runtime.sync_request()))
            await asyncio.sleep(SYNC_BURST_PERIOD_S if i < SYNC_BURST else SYNC_PERIOD_S)

    try:
        serve = _serve(ws, outbox, frame, Flood(rate=120.0), "frames")
        await _converse(ws, runtime, "camera", outbox, sync(), process(), serve)
    finally:
        runtime.camera_disconnected()
        log.info("camera disconnected from %s", _peer(ws))


def _marker(text: str | None) -> int | None:
    """The ``?marker=N`` a UGV connects with: the fiducial marker on its top."""
    if text is None:
        return None
    if not text.isdigit() or len(text) > 3:
        raise InvalidParameter(f"marker {text[:20]!r} is not a marker number")
    return check_marker(int(text))


@router.websocket("/ws/ugv/{ugv_id}")
async def ugv(ws: WebSocket, ugv_id: str) -> None:
    if not websocket_token_ok(ws):
        await _refuse_token(ws, "a UGV", "a valid token is required")
        return
    try:
        check_ugv_id(ugv_id)  # the HTTP routes' rule too: an id that drives can be addressed
        marker = _marker(ws.query_params.get("marker"))
    except (InvalidUGVId, InvalidParameter) as err:
        REFUSALS.refused("a UGV", ws, str(err))
        await ws.accept()
        await _close(ws, close_code_of(err), str(err))
        return
    runtime: ServerRuntime = ws.app.state.runtime
    await ws.accept()
    outbox = _outbox(runtime, ws)
    try:
        link = runtime.ugv_connected(ugv_id, outbox, marker)
    except UGVBusy as err:
        REFUSALS.refused(f"UGV {ugv_id}", ws, str(err))
        await _close(ws, close_code_of(err), str(err))
        return
    shown = "" if marker is None else f" (marker {marker})"
    log.info("UGV %s connected from %s%s", ugv_id, _peer(ws), shown)

    async def message(msg: Mapping[str, Any]) -> None:
        text = msg.get("text")
        if text is None:
            raise BadMessage("UGV messages are JSON text; got binary")
        parsed = decode_json(text)
        if isinstance(parsed, AckMsg):
            runtime.on_ack(link, parsed)
        elif not isinstance(parsed, ErrorMsg):
            raise BadMessage(f"a UGV sends acknowledgements, not {parsed.type!r}")

    try:
        serve = _serve(ws, outbox, message, Flood(), "messages")
        await _converse(ws, runtime, "ugv", outbox, serve)
    finally:
        runtime.ugv_disconnected(link, outbox)
        log.info("UGV %s disconnected from %s", ugv_id, _peer(ws))


@router.websocket("/ws/telemetry")
async def telemetry(ws: WebSocket) -> None:
    """Status as JSON text (at most ``telemetry_status_hz``) and the newest camera frame
    as binary JPEG (at most ``telemetry_frame_hz``). A slow client gets fewer updates, never
    late ones, and never slows the control loop. The stream is one-way."""
    if not websocket_token_ok(ws):
        await _refuse_token(ws, "a dashboard", "a valid token is required (?token=...)")
        return
    runtime: ServerRuntime = ws.app.state.runtime
    await ws.accept()
    log.info("dashboard connected from %s", _peer(ws))
    client = TelemetryClient(ws, send_timeout_s=runtime.settings.peer_send_timeout_s)
    runtime.telemetry.add(client)

    async def message(msg: Mapping[str, Any]) -> None:
        raise BadMessage("the telemetry stream is one-way: send nothing")

    try:
        serve = _serve(ws, client, message, Flood(rate=20.0), "messages")
        await _converse(ws, runtime, "telemetry", client, serve)
    finally:
        runtime.telemetry.remove(client)
        log.info("dashboard disconnected from %s", _peer(ws))
