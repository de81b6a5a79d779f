"""``ispace ugv``: the simulated UGV as a process (the I/O shell around its cores).

It runs the kinematics at 100 Hz, executes the newest valid command from the server,
acknowledges each with its receive and apply times, and stops by itself (the intake's
watchdog) when commands stop. It reconnects with backoff and, after a reconnect,
moves again only on fresh commands. Its true pose (simulation only) is published on
its own WebSocket endpoint for the camera; the server never connects to it.
"""

from __future__ import annotations

import asyncio
import contextlib
import logging
import math
import time

from websockets.asyncio.client import connect
from websockets.asyncio.server import ServerConnection, serve
from websockets.exceptions import ConnectionClosed, InvalidStatus, WebSocketException

from shared.errors import InvalidParameter, IspaceError
from shared.startup import (
    POLICY_VIOLATION,
    close_refused_for_good,
    handshake_refused_for_good,
)
from shared.tasks import run_until_interrupted, until_first_ends
from shared.wire import AckMsg, CommandMsg, PoseMsg, Verdict, decode_json, encode_json
from ugv_client.intake import MAX_COMMAND_AGE_S as MAX_COMMAND_AGE_S  # callers look here
from ugv_client.intake import CommandIntake, IntakeParams
from ugv_client.kinematics import DiffDrive, UGVParams
from ugv_client.settings import UGVSettings as UGVSettings  # callers look here

log = logging.getLogger("ispace.ugv")
PHYSICS_HZ = 100.0
TRUTH_HZ = 50.0
REFUSED_RETRY_S = 1.0
RECONNECT_S = 0.5
CLOSE_TIMEOUT_S = 1.0  # a closing handshake with a server that does not answer


class SimulatedUGV:
    def __init__(self, settings: UGVSettings) -> None:
        self.settings = settings
        start = (settings.start_x, settings.start_y, math.radians(settings.start_theta_deg))
        params = UGVParams(
            lag_scale=settings.lag_scale,
            speed_scale=settings.speed_scale,
            slip_noise=settings.slip_noise,
        )
        self.body = DiffDrive(start, params, seed=settings.seed)
        self.intake = CommandIntake(
            IntakeParams(cmd_timeout_s=settings.cmd_timeout_s, max_age_s=settings.max_age_s)
        )
        self.truth_port = settings.truth_port

    # -- physics ------------------------------------------------------------------------
    async def physics(self) -> None:
        period = 1.0 / PHYSICS_HZ
        last = time.monotonic()
        while True:
            await asyncio.sleep(period)
            now_mono = time.monotonic()
            v, w = self.intake.twist(time.time())
            self.body.advance(max(now_mono - last, 1e-4), v, w)
            last = now_mono

    def pose_msg(self) -> PoseMsg:
        s = self.body.state
        v, w = s.twist(self.body.params.track_m)
        return PoseMsg(
            t=time.time(),
            x=s.x,
            y=s.y,
            theta=s.theta,
            linear_x=v,
            angular_z=w,
            id=self.settings.id,
            marker=self.settings.marker,
        )

    # -- the truth endpoint (for the camera and scoring) ----------------------------
    async def truth(self, ws: ServerConnection) -> None:
        with contextlib.suppress(ConnectionClosed):
            while True:
                await ws.send(encode_json(self.pose_msg()))
                await asyncio.sleep(1.0 / TRUTH_HZ)

    # -- the link to the server -----------------------------------------------------
    def accept(self, cmd: CommandMsg) -> AckMsg:
        """Judge a command and acknowledge it (with the true pose, for scoring)."""
        ack = self.intake.take(cmd, time.time(), self.body.state.pose)
        if ack.verdict == Verdict.STALE:
            log.warning(
                "refused command %d: it may be %.2f s old, over the %.2f s limit",
                cmd.seq,
                ack.age_s,
                self.settings.max_age_s,
            )
        return ack

    async def link(self) -> None:
        """One connection to the server, until it closes (a retry is the caller's).
        ``async with``, not ``async for ws in connect(...)``: the connection is closed by
        this task whatever ends it (a close, an error, Ctrl-C), not later by the loop's
        finalizer of an abandoned generator."""
        uri = f"{self.settings.server.rstrip('/')}/ws/ugv/{self.settings.id}"
        if self.settings.marker is not None:
            uri += f"?marker={self.settings.marker}"  # so the server knows which is ours
        headers = {"Authorization": f"Bearer {self.settings.token}"}
        async with connect(
            uri,
            additional_headers=headers,
            proxy=None,
            compression=None,
            open_timeout=5,
            close_timeout=CLOSE_TIMEOUT_S,
        ) as ws:
            # A new session: forget the old one's commands, move only on fresh ones.
            self.intake = CommandIntake(self.intake.params)
            log.info("connected to %s", uri)
            try:
                async for raw in ws:
                    try:
                        msg = decode_json(raw)
                    except IspaceError as err:
                        log.warning("bad message from the server: %s", err)
                        continue
                    if isinstance(msg, CommandMsg):
                        await ws.send(encode_json(self.accept(msg)))
                    else:
                        log.info("server says: %s", msg)
                # The server closed the link cleanly: nothing more will come.
            except ConnectionClosed as closed:
                # A closed link is knowable at once (a dead server's kernel resets the
                # socket): stop now (the finally), not when the watchdog runs out.
                self.intake.halt()
                if closed.rcvd is not None and close_refused_for_good(
                    closed.rcvd.code, closed.rcvd.reason
                ):
                    raise token_refused(uri, closed.rcvd.reason) from None
                log.warning("link to the server closed (%s); reconnecting", closed)
                if closed.rcvd is not None and closed.rcvd.code == POLICY_VIOLATION:
                    # Refused for now (our id taken by a live connection, say): retry,
                    # but slowly; an immediate retry would only be refused again.
                    log.error("the server refused us: %s", closed.rcvd.reason)
                    await asyncio.sleep(REFUSED_RETRY_S)
            finally:
                self.intake.halt()  # however the link ended: no command is left to run

    async def run(self) -> None:
        async with serve(
            self.truth, self.settings.truth_host, self.settings.truth_port, compression=None
        ) as server:
            self.truth_port = server.sockets[0].getsockname()[1] if server.sockets else 0
            log.info("true pose published on ws://%s:%d", self.settings.truth_host, self.truth_port)
            # Both end before the truth server closes: nothing is left for the loop's
            # clean-up to finalize (a traceback on Ctrl-C, now and then).
            await until_first_ends(self.physics(), self._link_forever())

    async def _link_forever(self) -> None:
        """Connect again and again, whatever ends a connection or a handshake but a
        refused token: a server that dies mid-handshake (its restart) fails it with
        InvalidMessage, which ``async for ws in connect`` used to retry by itself."""
        while True:
            try:
                await self.link()
            except (WebSocketException, OSError, TimeoutError) as exc:
                if isinstance(exc, InvalidStatus) and handshake_refused_for_good(
                    exc.response.status_code
                ):
                    raise token_refused(self.settings.server, str(exc)) from None
                log.warning("cannot reach the server (%s); retrying", exc)
                await asyncio.sleep(RECONNECT_S)


def token_refused(uri: str, reason: str) -> InvalidParameter:
    """A refusal no retry can cure: the process ends with it (``ispace ugv`` exits 2)."""
    return InvalidParameter(
        f"the server at {uri} refused this UGV's token (ISPACE_TOKEN): {reason or 'no reason'}"
    )


def main(settings: UGVSettings) -> None:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s ugv %(message)s")
    run_until_interrupted(SimulatedUGV(settings).run())
