"""WebSocket endpoints: camera frames in, UGV commands out and acknowledgements in."""

from __future__ import annotations

import time

from fastapi import APIRouter, WebSocket, WebSocketDisconnect

from server.api.deps import websocket_token_ok
from server.runtime import ServerRuntime
from shared.errors import IspaceError
from shared.wire import AckMsg, ErrorMsg, decode_json, encode_json

router = APIRouter()
POLICY_VIOLATION = 1008
UNSUPPORTED = 1003
MAX_BAD_IN_A_ROW = 20
MAX_MESSAGES_PER_S = 200.0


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


async def _refuse(ws: WebSocket, reason: str) -> None:
    await ws.accept()
    await ws.close(code=POLICY_VIOLATION, reason=reason)


async def _error(ws: WebSocket, err: IspaceError | str, code: str = "bad_message") -> None:
    message = str(err)[:1000]
    await ws.send_text(encode_json(ErrorMsg(code=getattr(err, "code", code), message=message)))


@router.websocket("/ws/camera")
async def camera(ws: WebSocket) -> None:
    if not websocket_token_ok(ws):
        await _refuse(ws, "a valid token is required")
        return
    runtime: ServerRuntime = ws.app.state.runtime
    await ws.accept()
    bad, flood = 0, Flood(rate=120.0)
    try:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if flood.hit():
                await ws.close(code=POLICY_VIOLATION, reason="too many frames per second")
                return
            data = msg.get("bytes")
            if data is None:
                bad += 1
                await _error(ws, "camera frames are binary; got a text message")
            else:
                try:
                    await runtime.on_frame(data)
                    bad = 0
                except IspaceError as err:
                    runtime.metrics.bad_frames.inc()
                    bad += 1
                    await _error(ws, err)
            if bad >= MAX_BAD_IN_A_ROW:
                await ws.close(code=UNSUPPORTED, reason=f"{bad} bad frames in a row")
                return
    except WebSocketDisconnect:
        return


@router.websocket("/ws/ugv/{ugv_id}")
async def ugv(ws: WebSocket, ugv_id: str) -> None:
    if not websocket_token_ok(ws):
        await _refuse(ws, "a valid token is required")
        return
    if not (0 < len(ugv_id) <= 32 and ugv_id.replace("-", "").replace("_", "").isalnum()):
        await _refuse(ws, "a UGV id is 1-32 letters, digits, - or _")
        return
    runtime: ServerRuntime = ws.app.state.runtime
    await ws.accept()
    link = runtime.link(ugv_id, create=True)
    link.sender = ws
    bad, flood = 0, Flood()
    try:
        while True:
            msg = await ws.receive()
            if msg["type"] == "websocket.disconnect":
                return
            if flood.hit():
                await ws.close(code=POLICY_VIOLATION, reason="too many messages per second")
                return
            text = msg.get("text")
            if text is None:
                bad += 1
                await _error(ws, "UGV messages are JSON text; got binary")
            else:
                try:
                    parsed = decode_json(text)
                    if isinstance(parsed, AckMsg):
                        runtime.on_ack(link, parsed)
                        bad = 0
                    elif not isinstance(parsed, ErrorMsg):
                        bad += 1
                        await _error(ws, f"a UGV sends acknowledgements, not {parsed.type!r}")
                except IspaceError as err:
                    bad += 1
                    await _error(ws, err)
            if bad >= MAX_BAD_IN_A_ROW:
                await ws.close(code=UNSUPPORTED, reason=f"{bad} bad messages in a row")
                return
    except WebSocketDisconnect:
        return
    finally:
        if link.sender is ws:
            link.sender = None
