"""A user-space TCP proxy that delays traffic the way ``tc qdisc ... netem`` does.

This machine's kernel has no netem qdisc, so, as toxiproxy does, the delay is injected
by a proxy between the client and the upstream server. Each direction reads chunks as
they arrive, stamps every chunk with a release time and writes it out at that time.

The release time uses the very ``DelayModel`` the virtual-time harness uses, so the real
and simulated links have the same delay statistics for the same settings:

    release = max(arrival + serialization + loss stall + sampled delay, previous release)

The ``max`` keeps the byte order (TCP never reorders bytes), so jitter shows up as
head-of-line blocking, exactly as ``OrderedLink`` models it. Loss is modelled as a
retransmission stall on the chunk, never as dropped bytes, because TCP never drops bytes.

Settings can be read and changed while connections are open over a tiny HTTP API
(``GET /`` and ``POST /`` or ``PUT /``), like toxiproxy's; see ``ControlServer``.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import itertools
import json
import logging
import math
import re
from collections.abc import Callable, Mapping
from dataclasses import dataclass
from typing import Any, Literal, Self, TypeVar

import numpy as np
from pydantic import BaseModel, ConfigDict, Field, ValidationError

from shared.delay import DelayModel, DelaySpec, OrderedLink
from shared.errors import InvalidParameter

log = logging.getLogger(__name__)

Direction = Literal["client_to_upstream", "upstream_to_client"]
DIRECTIONS: tuple[Direction, Direction] = ("client_to_upstream", "upstream_to_client")

CHUNK_BYTES = 16 * 1024
# 40 flooding connections at a 60 s delay took the proxy to 887 MB: the count is capped.
MAX_PROXY_CONNECTIONS = 16
MAX_CONTROL_CONNECTIONS = 16
"""Read size: small enough that a rate cap is smooth, large enough to keep up with
loopback throughput."""

QUEUE_LIMIT_CHUNKS = 1000
"""Chunks held per direction, like netem's default ``limit 1000``. A full queue stops
reading, so TCP backpressure reaches the sender instead of memory growing."""

CONNECT_TIMEOUT_S = 5.0
CONTROL_REQUEST_TIMEOUT_S = 5.0
CONTROL_MAX_BODY_BYTES = 64 * 1024

BARE_DURATION_UNIT_S = 1e-3
"""A duration without a unit is in milliseconds, as tc-netem(8) says for delay and
jitter. (The generic tc(8) rule reads bare times as microseconds.)"""


# --------------------------------------------------------------------------- settings


class DirectionConfig(BaseModel):
    """What one direction of the link does to the bytes flowing through it."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    delay: DelaySpec = DelaySpec()
    # At least 1 kbit/s: below that one 16 KiB chunk takes hours, and byte order keeps
    # everything after it waiting even once the rate is lifted.
    rate_bps: float | None = Field(None, ge=125.0, allow_inf_nan=False)
    """Bytes per second cap; ``None`` is unlimited."""
    loss: float = Field(0.0, ge=0.0, le=1.0)
    """Probability that a chunk is "lost" and so stalls for ``loss_stall_s``."""
    loss_stall_s: float = Field(0.2, ge=0.0, le=60.0)
    """What a lost segment costs TCP: roughly one minimum retransmission timeout."""


class Endpoint(BaseModel):
    """A TCP address to connect to."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    host: str = Field(min_length=1)
    port: int = Field(ge=1, le=65535)


class ProxyConfig(BaseModel):
    """The upstream to forward to and what happens in each direction, set separately
    because real links (and the paper's camera/command paths) are asymmetric."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    upstream: Endpoint
    client_to_upstream: DirectionConfig = DirectionConfig()
    upstream_to_client: DirectionConfig = DirectionConfig()


M = TypeVar("M", bound=BaseModel)


def validated(model: type[M], data: object) -> M:
    """``model.model_validate(data)``, with failures as one-line ``InvalidParameter``s
    so the CLI and the control API can show them as they are. Strict: ``true`` or
    ``"0.1"`` for a number is a mistake to report, not a value to guess at."""
    try:
        return model.model_validate(data, strict=True)
    except ValidationError as err:
        raise InvalidParameter(describe_validation_error(err)) from None


def describe_validation_error(err: ValidationError) -> str:
    """One line naming each bad field by its dotted path, without echoing the input."""
    parts = []
    for item in err.errors(include_url=False, include_input=False):
        where = ".".join(str(p) for p in item["loc"]) or "value"
        parts.append(f"{where}: {item['msg']}")
    return "; ".join(parts)


def merge_settings(current: Mapping[str, Any], patch: Mapping[str, Any]) -> dict[str, Any]:
    """Deep-merge ``patch`` into ``current`` so a partial update only names what changes
    (``{"client_to_upstream": {"delay": {"delay_s": 0.3}}}`` keeps the jitter)."""
    merged = dict(current)
    for key, value in patch.items():
        old = merged.get(key)
        if isinstance(old, Mapping) and isinstance(value, Mapping):
            merged[key] = merge_settings(old, value)
        else:
            merged[key] = value
    return merged


def updated_config(current: ProxyConfig, patch: object) -> ProxyConfig:
    """The settings after applying a control-API update, or ``InvalidParameter``.

    ``counters`` is read-only state and is ignored, so a client may post back what it
    got from ``GET /``; the upstream cannot change while connections point at it.
    """
    if not isinstance(patch, Mapping):
        raise InvalidParameter("the body must be a JSON object")
    settings = {k: v for k, v in patch.items() if k != "counters"}
    new = validated(ProxyConfig, merge_settings(current.model_dump(), settings))
    if new.upstream != current.upstream:
        raise InvalidParameter("upstream cannot be changed at runtime; restart the proxy")
    return new


# --------------------------------------------------------------------------- scheduling


@dataclass(frozen=True)
class Stamp:
    """When a chunk that arrived at ``arrival`` may leave, and why."""

    arrival: float
    release: float
    lost: bool

    @property
    def delay_s(self) -> float:
        return self.release - self.arrival


def seeds_for(seed: int, connection: int, direction: int) -> tuple[int, int]:
    """Independent (delay, loss) seeds per connection and direction, reproducible from
    the proxy's one seed, so two connections never share a random stream."""
    state = np.random.SeedSequence(entropy=seed, spawn_key=(connection, direction))
    words = state.generate_state(2)
    return int(words[0]), int(words[1])


class ChunkScheduler:
    """Release times for the chunks of one direction of one connection; pure, no I/O.

    The delay comes from ``DelayModel`` through ``OrderedLink``, so a chunk never leaves
    before the one ahead of it. Settings are passed per chunk: a mid-run change applies
    to new chunks, while the random stream and the correlation state carry on.
    """

    def __init__(self, config: DirectionConfig, delay_seed: int = 0, loss_seed: int = 1) -> None:
        self._link = OrderedLink(DelayModel(config.delay, seed=delay_seed))
        self._loss_rng = np.random.default_rng(loss_seed)
        self._wire_free_at = -math.inf

    def schedule(self, arrival: float, size: int, config: DirectionConfig) -> Stamp:
        self._link.model.spec = config.delay
        start = self._serialized(arrival, size, config.rate_bps)
        lost = config.loss > 0.0 and float(self._loss_rng.random()) < config.loss
        if lost:
            start += config.loss_stall_s
        return Stamp(arrival=arrival, release=self._link.arrival(start), lost=lost)

    def _serialized(self, arrival: float, size: int, rate_bps: float | None) -> float:
        """When the last byte is on the wire: chunks queue behind each other at the
        rate, as netem's ``rate`` does."""
        if rate_bps is None:
            self._wire_free_at = arrival
            return arrival
        self._wire_free_at = max(arrival, self._wire_free_at) + size / rate_bps
        return self._wire_free_at


# --------------------------------------------------------------------------- counters


class DirectionCounters(BaseModel):
    """What one direction has done so far, over all connections."""

    model_config = ConfigDict(frozen=True)

    bytes_received: int
    bytes_delivered: int
    chunks: int
    lost_chunks: int
    current_delay_s: float
    mean_delay_s: float


class ProxyCounters(BaseModel):
    model_config = ConfigDict(frozen=True)

    connections_active: int
    connections_total: int
    client_to_upstream: DirectionCounters
    upstream_to_client: DirectionCounters


@dataclass
class _Tally:
    """The mutable counters behind ``DirectionCounters``."""

    bytes_received: int = 0
    bytes_delivered: int = 0
    chunks: int = 0
    lost_chunks: int = 0
    current_delay_s: float = 0.0
    total_delay_s: float = 0.0

    def stamped(self, size: int, stamp: Stamp) -> None:
        self.bytes_received += size
        self.chunks += 1
        self.lost_chunks += int(stamp.lost)
        self.current_delay_s = stamp.delay_s
        self.total_delay_s += stamp.delay_s

    def snapshot(self) -> DirectionCounters:
        mean = self.total_delay_s / self.chunks if self.chunks else 0.0
        return DirectionCounters(
            bytes_received=self.bytes_received,
            bytes_delivered=self.bytes_delivered,
            chunks=self.chunks,
            lost_chunks=self.lost_chunks,
            current_delay_s=self.current_delay_s,
            mean_delay_s=mean,
        )


# --------------------------------------------------------------------------- I/O: pumps


class _Pump:
    """Moves one direction of one connection: a reader stamps chunks into a bounded
    queue, a writer sleeps until each release time, writes and drains (backpressure).
    End of stream is passed on as a half-close once everything queued is written."""

    def __init__(
        self,
        source: asyncio.StreamReader,
        sink: asyncio.StreamWriter,
        scheduler: ChunkScheduler,
        settings: Callable[[], DirectionConfig],
        tally: _Tally,
    ) -> None:
        self._source = source
        self._sink = sink
        self._scheduler = scheduler
        self._settings = settings
        self._tally = tally
        self._queue: asyncio.Queue[tuple[float, bytes] | None] = asyncio.Queue(QUEUE_LIMIT_CHUNKS)

    async def run(self) -> None:
        async with asyncio.TaskGroup() as group:
            group.create_task(self._read())
            group.create_task(self._write())

    async def _read(self) -> None:
        loop = asyncio.get_running_loop()
        while data := await self._source.read(CHUNK_BYTES):
            stamp = self._scheduler.schedule(loop.time(), len(data), self._settings())
            self._tally.stamped(len(data), stamp)
            await self._queue.put((stamp.release, data))
        await self._queue.put(None)  # end of stream

    async def _write(self) -> None:
        loop = asyncio.get_running_loop()
        while (item := await self._queue.get()) is not None:
            release, data = item
            if (wait := release - loop.time()) > 0:
                await asyncio.sleep(wait)
            self._sink.write(data)
            self._tally.bytes_delivered += len(data)
            await self._sink.drain()
        if self._sink.can_write_eof():
            self._sink.write_eof()
        else:
            self._sink.close()


# --------------------------------------------------------------------------- I/O: proxy


class _TcpService:
    """A listening socket whose connection tasks are tracked, so that ``stop`` can end
    them; subclasses say what to do with each connection."""

    def __init__(self, host: str, port: int, what: str, max_connections: int) -> None:
        if max_connections < 1:
            raise InvalidParameter(f"max connections must be at least 1, got {max_connections}")
        self._host = host
        self._port = port
        self._what = what
        self._max_connections = max_connections
        self._server: asyncio.Server | None = None
        self._connections: set[asyncio.Task[None]] = set()

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind the listening socket; ``InvalidParameter`` if the address is unusable."""
        try:
            self._server = await asyncio.start_server(self._track, self._host, self._port)
        except OSError as err:
            where = f"{self._host}:{self._port}"
            raise InvalidParameter(f"cannot listen on {where}: {err.strerror or err}") from None

    async def stop(self) -> None:
        """Stop listening and close every open connection."""
        if self._server is None:
            return
        self._server.close()
        for task in list(self._connections):
            task.cancel()
        await asyncio.gather(*self._connections, return_exceptions=True)
        await self._server.wait_closed()
        self._server = None

    def bound_port(self) -> int:
        """The bound port (the one the OS picked when 0 was asked for)."""
        if self._server is None:
            raise RuntimeError(f"the {self._what} is not started")
        return int(self._server.sockets[0].getsockname()[1])

    async def _track(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        if len(self._connections) >= self._max_connections:
            # Each connection buffers up to a delay's worth of bytes: the count bounds
            # the memory a flood of clients can take.
            log.warning("%s: refusing a connection beyond %d", self._what, self._max_connections)
            _abort(writer)
            return
        self._connections.add(task)
        try:
            await self._connection(reader, writer)
        except asyncio.CancelledError:
            # Only stop() cancels this task, and asyncio's stream server would log a
            # cancelled callback task as an error; the connection is closed by now.
            pass
        finally:
            self._connections.discard(task)

    async def _connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        raise NotImplementedError


class NetemProxy(_TcpService):
    """Listens for clients and forwards each one to the upstream through two delayed
    directions. ``config`` can be replaced at runtime (``update``) without dropping
    connections: every new chunk reads the current settings."""

    def __init__(
        self,
        config: ProxyConfig,
        *,
        listen_host: str = "127.0.0.1",
        listen_port: int = 0,
        seed: int = 0,
        max_connections: int = MAX_PROXY_CONNECTIONS,
    ) -> None:
        if seed < 0:
            raise InvalidParameter(f"the seed must not be negative, got {seed}")
        super().__init__(listen_host, listen_port, "proxy", max_connections)
        self._config = config
        self._seed = seed
        self._numbers = itertools.count()
        self._tallies = {d: _Tally() for d in DIRECTIONS}
        self._total = 0

    @property
    def listen_host(self) -> str:
        return self._host

    @property
    def listen_port(self) -> int:
        """The bound port (the one the OS picked when 0 was asked for)."""
        return self.bound_port()

    @property
    def config(self) -> ProxyConfig:
        return self._config

    @property
    def counters(self) -> ProxyCounters:
        return ProxyCounters(
            connections_active=len(self._connections),
            connections_total=self._total,
            client_to_upstream=self._tallies["client_to_upstream"].snapshot(),
            upstream_to_client=self._tallies["upstream_to_client"].snapshot(),
        )

    def update(self, patch: object) -> ProxyConfig:
        """Apply a (partial) settings update; ``InvalidParameter`` leaves them as they were."""
        self._config = updated_config(self._config, patch)
        log.info("netem settings changed: %s", self._config.model_dump_json())
        return self._config

    def snapshot(self) -> dict[str, Any]:
        """Settings and counters, in the shape ``GET /`` returns and ``update`` accepts."""
        return {**self._config.model_dump(), "counters": self.counters.model_dump()}

    def direction_config(self, direction: Direction) -> DirectionConfig:
        """The current settings of one direction."""
        if direction == "client_to_upstream":
            return self._config.client_to_upstream
        return self._config.upstream_to_client

    async def _connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        self._total += 1
        await self._serve(next(self._numbers), reader, writer)

    async def _serve(
        self, number: int, client_r: asyncio.StreamReader, client_w: asyncio.StreamWriter
    ) -> None:
        upstream = self._config.upstream
        try:
            up_r, up_w = await asyncio.wait_for(
                asyncio.open_connection(upstream.host, upstream.port), CONNECT_TIMEOUT_S
            )
        except (OSError, TimeoutError) as err:
            log.warning("cannot reach upstream %s:%s: %s", upstream.host, upstream.port, err)
            _abort(client_w)
            return
        try:
            async with asyncio.TaskGroup() as group:
                group.create_task(self._pump(number, 0, client_r, up_w).run())
                group.create_task(self._pump(number, 1, up_r, client_w).run())
        except* (OSError, EOFError) as errors:
            log.info("connection %d ended: %s", number, errors.exceptions[0])
            _abort(client_w)
            _abort(up_w)
        finally:
            await _close(client_w, up_w)

    def _pump(
        self, number: int, index: int, source: asyncio.StreamReader, sink: asyncio.StreamWriter
    ) -> _Pump:
        direction = DIRECTIONS[index]
        delay_seed, loss_seed = seeds_for(self._seed, number, index)
        scheduler = ChunkScheduler(self.direction_config(direction), delay_seed, loss_seed)
        settings = functools.partial(self.direction_config, direction)
        return _Pump(source, sink, scheduler, settings, self._tallies[direction])


def _abort(writer: asyncio.StreamWriter) -> None:
    """Drop a connection at once (a reset), for when the other side already failed."""
    writer.transport.abort()


async def _close(*writers: asyncio.StreamWriter) -> None:
    """Close every writer first, then wait: a cancellation while waiting (stop())
    must not leave the other socket open."""
    for writer in writers:
        writer.close()
    for writer in writers:
        with contextlib.suppress(OSError):
            await writer.wait_closed()


# --------------------------------------------------------------------------- control API


class HttpError(Exception):
    """A request the control API refuses, with the status to answer."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


@dataclass(frozen=True)
class HttpRequest:
    method: str
    path: str
    headers: dict[str, str]
    body: bytes = b""


_REASONS = {
    200: "OK",
    400: "Bad Request",
    404: "Not Found",
    405: "Method Not Allowed",
    408: "Request Timeout",
    411: "Length Required",
    413: "Content Too Large",
}


def parse_request_head(head: bytes) -> HttpRequest:
    """Request line and headers (without the body) of a minimal HTTP/1.x request."""
    try:
        text = head.decode("latin-1")
    except UnicodeDecodeError:  # pragma: no cover - latin-1 decodes every byte
        raise HttpError(400, "the request head is not text") from None
    lines = text.replace("\r\n", "\n").split("\n")
    parts = lines[0].split(" ")
    if len(parts) != 3 or not parts[2].startswith("HTTP/1."):
        raise HttpError(400, "malformed request line")
    headers: dict[str, str] = {}
    for line in lines[1:]:
        if not line:
            continue
        name, sep, value = line.partition(":")
        if not sep or not name.strip():
            raise HttpError(400, "malformed header line")
        headers[name.strip().lower()] = value.strip()
    return HttpRequest(method=parts[0].upper(), path=parts[1].split("?", 1)[0], headers=headers)


def content_length(headers: Mapping[str, str]) -> int:
    """The body size a request announces; chunked bodies are not supported."""
    if "transfer-encoding" in headers:
        raise HttpError(411, "send the body with a Content-Length, not chunked")
    raw = headers.get("content-length", "0")
    if not raw.isdigit():
        raise HttpError(400, "Content-Length must be a non-negative integer")
    length = int(raw)
    if length > CONTROL_MAX_BODY_BYTES:
        raise HttpError(413, f"the body is larger than {CONTROL_MAX_BODY_BYTES} bytes")
    return length


def render_response(status: int, payload: object, extra_headers: str = "") -> bytes:
    """A complete HTTP/1.1 response with a one-line JSON body; the connection closes."""
    body = json.dumps(payload, separators=(",", ":")).encode() + b"\n"
    head = (
        f"HTTP/1.1 {status} {_REASONS.get(status, 'Error')}\r\n"
        "Content-Type: application/json\r\n"
        f"Content-Length: {len(body)}\r\n"
        f"{extra_headers}"
        "Connection: close\r\n\r\n"
    )
    return head.encode("latin-1") + body


def decode_json_body(body: bytes) -> object:
    try:
        return json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise HttpError(400, f"malformed JSON: {err}") from None
    except RecursionError:
        raise HttpError(400, "malformed JSON: nested too deeply") from None


class ControlServer(_TcpService):
    """``GET /`` shows a proxy's settings and counters; ``POST /`` or ``PUT /`` with a
    (partial) JSON object of the same shape changes them. One request per connection."""

    def __init__(self, proxy: NetemProxy, host: str = "127.0.0.1", port: int = 0) -> None:
        super().__init__(host, port, "control server", MAX_CONTROL_CONNECTIONS)
        self._proxy = proxy

    @property
    def host(self) -> str:
        return self._host

    @property
    def port(self) -> int:
        return self.bound_port()

    @property
    def url(self) -> str:
        host = f"[{self._host}]" if ":" in self._host else self._host
        return f"http://{host}:{self.port}/"

    async def _connection(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        try:
            writer.write(await self._respond(reader))
            await writer.drain()
        except OSError:
            pass  # the client went away: nobody to answer
        finally:
            writer.close()

    async def _respond(self, reader: asyncio.StreamReader) -> bytes:
        try:
            async with asyncio.timeout(CONTROL_REQUEST_TIMEOUT_S):
                request = await _read_request(reader)
            return self.answer(request)
        except TimeoutError:
            return render_response(408, {"error": "the request took too long"})
        except HttpError as err:
            return render_response(err.status, {"error": err.message})

    def answer(self, request: HttpRequest) -> bytes:
        """The response to one parsed request; pure apart from changing the settings."""
        if request.path != "/":
            raise HttpError(404, f"no such resource {request.path!r}; use /")
        if request.method == "GET":
            return render_response(200, self._proxy.snapshot())
        if request.method not in ("POST", "PUT"):
            allow = "Allow: GET, POST, PUT\r\n"
            return render_response(405, {"error": "use GET, POST or PUT"}, allow)
        try:
            self._proxy.update(decode_json_body(request.body))
        except InvalidParameter as err:
            raise HttpError(400, str(err)) from None
        return render_response(200, self._proxy.snapshot())


async def _read_request(reader: asyncio.StreamReader) -> HttpRequest:
    try:
        head = await reader.readuntil(b"\r\n\r\n")
    except asyncio.LimitOverrunError:
        raise HttpError(413, "the request head is too large") from None
    except asyncio.IncompleteReadError:
        raise HttpError(400, "the request ended before its head did") from None
    request = parse_request_head(head)
    length = content_length(request.headers)
    try:
        body = await reader.readexactly(length)
    except asyncio.IncompleteReadError:
        raise HttpError(400, "the body is shorter than its Content-Length") from None
    return HttpRequest(request.method, request.path, request.headers, body)


# --------------------------------------------------------------------------- CLI parsing

_NUMBER = r"([+-]?(?:\d+(?:\.\d*)?|\.\d+)(?:[eE][+-]?\d+)?)"
_TIME_UNITS_S = {
    "": BARE_DURATION_UNIT_S,
    "s": 1.0,
    "sec": 1.0,
    "secs": 1.0,
    "ms": 1e-3,
    "msec": 1e-3,
    "msecs": 1e-3,
    "us": 1e-6,
    "usec": 1e-6,
    "usecs": 1e-6,
}
_PREFIXES = {"": 1.0, "k": 1e3, "m": 1e6, "g": 1e9, "t": 1e12}
_PREFIXES.update({"ki": 1024.0, "mi": 1024.0**2, "gi": 1024.0**3, "ti": 1024.0**4})
_RATE_UNITS_BYTES = {f"{p}bit": f / 8.0 for p, f in _PREFIXES.items()}
_RATE_UNITS_BYTES.update({f"{p}bps": f for p, f in _PREFIXES.items()})
_RATE_UNITS_BYTES[""] = 1.0 / 8.0  # tc: a bare rate is in bits per second


def _number_and_unit(text: str, what: str, example: str) -> tuple[float, str]:
    match = re.fullmatch(_NUMBER + r"\s*([a-zA-Z%]*)", text.strip())
    if match is None:
        raise InvalidParameter(f"{what} must be a number with a unit like {example}, got {text!r}")
    value = float(match.group(1))
    if not math.isfinite(value):  # 1e999 matches the pattern
        raise InvalidParameter(f"{what} must be finite, got {text!r}")
    if value < 0:
        raise InvalidParameter(f"{what} must not be negative, got {text!r}")
    return value, match.group(2).lower()


def parse_duration(text: str) -> float:
    """Seconds from a tc-style time: ``150ms``, ``0.15s``, ``150us``, ``150`` (= ms)."""
    value, unit = _number_and_unit(text, "a duration", "150ms or 0.15s")
    if unit not in _TIME_UNITS_S:
        raise InvalidParameter(
            f"unknown time unit {unit!r} in {text!r}; use s, ms or us (a bare number is ms)"
        )
    return value * _TIME_UNITS_S[unit]


def parse_percentage(text: str) -> float:
    """A fraction in [0, 1] from ``25%`` or ``0.25``."""
    value, unit = _number_and_unit(text, "a percentage", "25% or 0.25")
    if unit not in ("", "%"):
        raise InvalidParameter(f"a percentage ends in '%' or has no unit, got {text!r}")
    fraction = value / 100.0 if unit == "%" else value
    if fraction > 1.0:
        hint = f"; did you mean {text.strip()}%?" if unit == "" else ""
        raise InvalidParameter(f"a percentage must be at most 100% (1.0), got {text!r}{hint}")
    return fraction


def parse_rate(text: str) -> float:
    """Bytes per second from a tc-style rate: ``1mbit``, ``500kbit``, ``100kbps``.

    As in tc, ``bit`` units (and a bare number) are bits per second and ``bps`` units
    are bytes per second; k/m/g/t are powers of 1000 and ki/mi/gi/ti powers of 1024.
    """
    value, unit = _number_and_unit(text, "a rate", "1mbit or 100kbps")
    if unit not in _RATE_UNITS_BYTES:
        raise InvalidParameter(
            f"unknown rate unit {unit!r} in {text!r}; use bit, kbit, mbit, ... (bits/s) "
            "or bps, kbps, mbps, ... (bytes/s)"
        )
    rate = value * _RATE_UNITS_BYTES[unit]
    if rate <= 0:
        raise InvalidParameter(f"a rate must be positive, got {text!r}")
    return rate


def parse_endpoint(text: str, *, allow_port_zero: bool = False) -> tuple[str, int]:
    """``(host, port)`` from ``HOST:PORT`` or ``[IPV6]:PORT``."""
    match = re.fullmatch(r"\[([^\]]+)\]:(\d+)|([^:\[\]]+):(\d+)", text.strip())
    if match is None:
        raise InvalidParameter(f"an address must be HOST:PORT, got {text!r}")
    host = match.group(1) or match.group(3)
    port = int(match.group(2) or match.group(4))
    lowest = 0 if allow_port_zero else 1
    if not lowest <= port <= 65535:
        raise InvalidParameter(f"a port must be {lowest}..65535, got {port} in {text!r}")
    return host, port
