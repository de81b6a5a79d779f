"""The Foxglove port's gate: it checks who calls, then relays to the SDK's server.

The SDK's WebSocket server (foxglove-sdk 0.30) has no hook at its handshake: it checks
the subprotocol and nothing else, so any web page open in a browser on the host could
read the camera and the true poses from it (63 JPEGs in 4 s with
``Origin: http://evil.example``). So the SDK listens on a private loopback address
(see :func:`private_loopback`) and this gate listens on ``--foxglove-port``. Each
connection's HTTP upgrade request is read (bounded) and checked:

- the token, as the server's other WebSockets take it: ``?token=...`` in the URL (what
  a Foxglove app's connection URL can carry) or ``Authorization: Bearer ...``; else 401;
- the ``Origin``, when there is one (a browser always sends it): the server's own
  origins, or one allowed with ``--foxglove-origin`` (the Foxglove web app's
  ``https://app.foxglove.dev``, say); else 403.

A request that passes is sent on to the SDK unchanged, and from then on bytes are
copied both ways, each write awaited: the gate holds at most a transport buffer per
direction, and a slow viewer's back-pressure reaches the SDK, which drops its oldest
messages as before. The gate runs on a thread of its own with its own event loop, so
the relayed grids and JPEGs never cost the control loop's time. A shell (sockets).
"""

from __future__ import annotations

import asyncio
import contextlib
import hmac
import ipaddress
import logging
import secrets
import socket
import threading
import time
from collections.abc import Iterable
from urllib.parse import parse_qs, urlsplit

from shared.errors import InvalidParameter

log = logging.getLogger("ispace.foxglove")

MAX_REQUEST_BYTES = 16 * 1024  # an upgrade request's head; a browser's is under 2 kB
REQUEST_TIMEOUT_S = 10.0  # to send that head: a silent connection is dropped
MAX_VIEWERS = 16  # connections relayed at once; more are refused (503)
CHUNK_BYTES = 64 * 1024
REFUSAL_LOG_PERIOD_S = 1.0
LOOPBACK_NAMES = ("127.0.0.1", "localhost", "[::1]")
SCHEMES = ("http", "https")


def is_loopback(host: str) -> bool:
    """Whether ``host`` (a bind address) is reachable from this machine only."""
    name = host.strip("[]").lower()
    if name == "localhost":
        return True
    try:
        return ipaddress.ip_address(name).is_loopback
    except ValueError:
        return False


def private_loopback() -> str:
    """A random address of 127.0.0.0/8 for the SDK's own server, where the host has
    the whole block (Linux): a page cannot find the SDK's port by scanning 127.0.0.1's
    ports, since it would have 2^24 addresses times the ports to try. Where only
    127.0.0.1 is loopback (macOS), 127.0.0.1."""
    for _ in range(4):
        a, b, c = secrets.randbelow(256), secrets.randbelow(256), 1 + secrets.randbelow(254)
        candidate = f"127.{a}.{b}.{c}"
        try:
            with socket.create_server((candidate, 0)):
                return candidate
        except OSError:
            continue
    return "127.0.0.1"


def own_origins(host: str, ports: Iterable[int]) -> set[str]:
    """The server's own origins: ``http://HOST:PORT`` for the server's ports, and for a
    loopback host each name of loopback."""
    names = set(LOOPBACK_NAMES) if is_loopback(host) else set()
    if host not in ("0.0.0.0", "::", ""):
        names.add(f"[{host}]" if ":" in host else host)
    return {f"{scheme}://{name}:{port}" for name in names for port in ports for scheme in SCHEMES}


class Refusal(Exception):
    """A request the gate does not pass on: the HTTP status and a line saying why."""

    def __init__(self, status: int, reason: str, why: str) -> None:
        super().__init__(why)
        self.status = status
        self.reason = reason
        self.why = why


def _headers(head: bytes) -> tuple[str, dict[str, str]]:
    """The request target and the headers (lower-case names; the last of repeats)."""
    lines = head.decode("latin-1").split("\r\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or parts[0] != "GET":
        raise Refusal(400, "Bad Request", "not a WebSocket upgrade request")
    headers: dict[str, str] = {}
    for line in lines[1:]:
        name, colon, value = line.partition(":")
        if colon:
            headers[name.strip().lower()] = value.strip()
    return parts[1], headers


def check_request(head: bytes, token: str, origins: set[str]) -> None:
    """Refusal unless the upgrade request carries the token and, if it has an Origin,
    one of ``origins``. The token's value is never put in a refusal."""
    target, headers = _headers(head)
    presented: str | None = None
    auth = headers.get("authorization", "")
    if auth.lower().startswith("bearer "):
        presented = auth[7:].strip()
    if presented is None:
        values = parse_qs(urlsplit(target).query).get("token")
        presented = values[0] if values else None
    if (
        not token
        or presented is None
        or not hmac.compare_digest(token.encode(), presented.encode())
    ):
        given = "no token" if presented is None else "a wrong token"
        raise Refusal(
            401,
            "Unauthorized",
            f"{given}: connect to ws://HOST:PORT/?token=$ISPACE_TOKEN",
        )
    origin = headers.get("origin")
    if origin is not None and origin.lower() not in origins:
        raise Refusal(
            403,
            "Forbidden",
            f"the Origin {origin[:100]!r} is not the server's own: allow it with "
            "--foxglove-origin (ISPACE_SERVER_FOXGLOVE_ORIGINS)",
        )


class FoxgloveGate:
    """Listens on ``host:port`` (0: a free port), checks each upgrade request
    (:func:`check_request`), and relays the ones that pass to ``backend``."""

    def __init__(
        self,
        host: str,
        port: int,
        backend: tuple[str, int],
        token: str,
        origins: Iterable[str] = (),
        server_port: int | None = None,
        max_viewers: int = MAX_VIEWERS,
    ) -> None:
        self.backend = backend
        self.token = token
        self.max_viewers = max_viewers
        self.viewers = 0
        self._refused_at: dict[str, float] = {}
        self._held: dict[str, int] = {}
        try:
            # Bound here, so that a port in use is one line at start-up.
            self._socket = socket.create_server((host, port), reuse_port=False)
        except OSError as err:
            raise InvalidParameter(
                f"cannot serve Foxglove on {host}:{port} ({err.strerror or err}): choose "
                "another --foxglove-port (ISPACE_SERVER_FOXGLOVE_PORT)"
            ) from None
        self.port = int(self._socket.getsockname()[1])
        ports = [self.port] if server_port is None else [self.port, server_port]
        # Allowed Origins: the server's own, and those named; compared lower-case, as a
        # browser sends them (scheme://host:port, no path).
        self.origins = own_origins(host, ports) | {o.lower().rstrip("/") for o in origins}
        self._loop = asyncio.new_event_loop()
        self._server: asyncio.Server | None = None
        started = threading.Event()
        self._thread = threading.Thread(
            target=self._run, args=(started,), name="ispace-foxglove-gate", daemon=True
        )
        self._thread.start()
        started.wait(10)

    def _run(self, started: threading.Event) -> None:
        asyncio.set_event_loop(self._loop)

        async def serve() -> None:
            self._server = await asyncio.start_server(
                self._serve, sock=self._socket, limit=MAX_REQUEST_BYTES
            )
            started.set()

        self._loop.run_until_complete(serve())
        self._loop.run_forever()
        # Stopped: close what is left, then the loop.
        tasks = asyncio.all_tasks(self._loop)
        for task in tasks:
            task.cancel()
        self._loop.run_until_complete(asyncio.gather(*tasks, return_exceptions=True))
        self._loop.close()

    def close(self) -> None:
        def stop() -> None:
            if self._server is not None:
                self._server.close()
            self._loop.stop()

        with contextlib.suppress(RuntimeError):  # the loop is closed already
            self._loop.call_soon_threadsafe(stop)
        self._thread.join(timeout=5)

    # -- one connection ---------------------------------------------------------------
    async def _serve(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        peer = _peer(writer)
        try:
            try:
                async with asyncio.timeout(REQUEST_TIMEOUT_S):
                    head = await reader.readuntil(b"\r\n\r\n")
            except (asyncio.LimitOverrunError, ValueError):
                raise Refusal(
                    431, "Request Header Fields Too Large", "a request head over 16 kB"
                ) from None
            except (asyncio.IncompleteReadError, TimeoutError, OSError):
                return  # it left, or sent nothing: nothing to answer
            if self.viewers >= self.max_viewers:
                raise Refusal(503, "Service Unavailable", f"{self.max_viewers} viewers already")
            check_request(head, self.token, self.origins)
        except Refusal as refused:
            self._log_refusal(peer, refused.why)
            await _answer(writer, refused)
            return
        await self._relay(peer, head, reader, writer)

    async def _relay(
        self,
        peer: str,
        head: bytes,
        reader: asyncio.StreamReader,
        writer: asyncio.StreamWriter,
    ) -> None:
        try:
            up_reader, up_writer = await asyncio.open_connection(*self.backend)
        except OSError as err:
            log.warning("the Foxglove server is not reachable (%s)", err)
            await _answer(writer, Refusal(502, "Bad Gateway", "the Foxglove server is down"))
            return
        self.viewers += 1
        log.info("Foxglove viewer connected from %s", peer)
        try:
            up_writer.write(head)
            await up_writer.drain()
            pumps = [
                asyncio.ensure_future(_copy(reader, up_writer)),
                asyncio.ensure_future(_copy(up_reader, writer)),
            ]
            try:
                await asyncio.wait(pumps, return_when=asyncio.FIRST_COMPLETED)
            finally:
                for pump in pumps:
                    pump.cancel()
                for pump in pumps:
                    with contextlib.suppress(asyncio.CancelledError, Exception):
                        await pump
        except OSError:
            pass
        finally:
            self.viewers -= 1
            for w in (up_writer, writer):
                w.close()
                with contextlib.suppress(Exception):
                    await w.wait_closed()
            log.info("Foxglove viewer disconnected from %s", peer)

    def _log_refusal(self, peer: str, why: str) -> None:
        """At most a line a second per host: a page retrying in a loop floods nothing."""
        host = peer.rsplit(":", 1)[0]
        now = time.monotonic()
        if now - self._refused_at.get(host, float("-inf")) < REFUSAL_LOG_PERIOD_S:
            self._held[host] = self._held.get(host, 0) + 1
            return
        if len(self._refused_at) > 1024:
            self._refused_at.clear()
            self._held.clear()
        self._refused_at[host] = now
        held = self._held.pop(host, 0)
        more = f" (and {held} more refusals from that host)" if held else ""
        log.info("refused a Foxglove viewer from %s: %s%s", peer, why, more)


def _peer(writer: asyncio.StreamWriter) -> str:
    address = writer.get_extra_info("peername")
    if not address:
        return "an unknown address"
    host, port = address[0], address[1]
    return f"[{host}]:{port}" if ":" in host else f"{host}:{port}"


async def _answer(writer: asyncio.StreamWriter, refused: Refusal) -> None:
    body = (refused.why + "\n").encode()
    head = (
        f"HTTP/1.1 {refused.status} {refused.reason}\r\n"
        "Content-Type: text/plain; charset=utf-8\r\n"
        f"Content-Length: {len(body)}\r\n"
        "Connection: close\r\n\r\n"
    ).encode()
    with contextlib.suppress(Exception):
        writer.write(head + body)
        await asyncio.wait_for(writer.drain(), 2.0)
    writer.close()
    with contextlib.suppress(Exception):
        await asyncio.wait_for(writer.wait_closed(), 2.0)


async def _copy(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
    """Bytes from ``reader`` to ``writer`` until EOF, each write drained first."""
    while True:
        data = await reader.read(CHUNK_BYTES)
        if not data:
            return
        writer.write(data)
        await writer.drain()
