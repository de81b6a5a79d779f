"""The asyncio shell: a listening socket, and per connection two pumps that hold each
chunk until the release time ``netem.schedule`` gives it.

Each direction reads chunks as they arrive, stamps every chunk with a release time and
writes it out at that time. Settings are read per chunk, so ``NetemProxy.update``
changes the link under open connections.
"""

from __future__ import annotations

import asyncio
import contextlib
import functools
import itertools
import logging
from collections.abc import Callable
from typing import Any, Self

from netem.schedule import ChunkScheduler, ProxyCounters, Tally, seeds_for
from netem.units import DIRECTIONS, Direction, DirectionConfig, ProxyConfig, updated_config
from shared.errors import InvalidParameter

log = logging.getLogger(__name__)

CHUNK_BYTES = 16 * 1024
"""Read size: small enough that a rate cap is smooth, large enough to keep up with
loopback throughput."""

MAX_PROXY_CONNECTIONS = 16
"""40 flooding connections at a 60 s delay took the proxy to 887 MB: the count is capped."""

QUEUE_LIMIT_CHUNKS = 1000
"""Chunks held per direction, like netem's default ``limit 1000``. A full queue stops
reading, so TCP backpressure reaches the sender instead of memory growing."""

CONNECT_TIMEOUT_S = 5.0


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
        tally: Tally,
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


class NetemProxy:
    """Listens for clients and forwards each one to the upstream through two delayed
    directions. ``config`` can be replaced at runtime (``update``) without dropping
    connections: every new chunk reads the current settings.

    Use as ``async with NetemProxy(...) as proxy``, or ``start`` and ``stop``; ``stop``
    closes every open connection.
    """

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
        if max_connections < 1:
            raise InvalidParameter(f"max connections must be at least 1, got {max_connections}")
        self._host = listen_host
        self._port = listen_port
        self._max_connections = max_connections
        self._config = config
        self._seed = seed
        self._numbers = itertools.count()
        self._tallies = {d: Tally() for d in DIRECTIONS}
        self._total = 0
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

    @property
    def listen_host(self) -> str:
        return self._host

    @property
    def listen_port(self) -> int:
        """The bound port (the one the OS picked when 0 was asked for)."""
        if self._server is None:
            raise RuntimeError("the proxy is not started")
        return int(self._server.sockets[0].getsockname()[1])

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

    async def _track(self, reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        task = asyncio.current_task()
        assert task is not None
        if len(self._connections) >= self._max_connections:
            # Each connection buffers up to a delay's worth of bytes: the count bounds
            # the memory a flood of clients can take.
            log.warning("proxy: refusing a connection beyond %d", self._max_connections)
            _abort(writer)
            return
        self._connections.add(task)
        try:
            self._total += 1
            await self._serve(next(self._numbers), reader, writer)
        except asyncio.CancelledError:
            # Only stop() cancels this task, and asyncio's stream server would log a
            # cancelled callback task as an error; the connection is closed by now.
            pass
        finally:
            self._connections.discard(task)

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
