"""Helpers for the netem tests: an echo upstream, a proxy with its control API in front
of it, and round-trip timing.

Wall-clock checks use generous tolerances (the proxy never releases early, so lower
bounds are firm; upper bounds allow a noisy machine) and the median of a few samples.
"""

from __future__ import annotations

import asyncio
import contextlib
import statistics
from collections.abc import AsyncIterator, Awaitable
from typing import Any, TypeVar

from netem.control import ControlServer
from netem.proxy import NetemProxy
from netem.units import DirectionConfig, Endpoint, ProxyConfig
from shared.delay import DelaySpec

LOCAL = "127.0.0.1"
T = TypeVar("T")


def run(coro: Awaitable[T], timeout: float = 10.0) -> T:
    """Run one async test body with a hard bound, so a hang fails instead of blocking."""

    async def bounded() -> T:
        return await asyncio.wait_for(coro, timeout)

    return asyncio.run(bounded())


def direction(delay_s: float = 0.0, jitter_s: float = 0.0, **extra: Any) -> DirectionConfig:
    spec = {k: extra.pop(k) for k in ("correlation", "distribution") if k in extra}
    return DirectionConfig(delay=DelaySpec(delay_s=delay_s, jitter_s=jitter_s, **spec), **extra)


@contextlib.asynccontextmanager
async def echo_server() -> AsyncIterator[int]:
    """An upstream that sends every byte back and closes when the client is done."""

    async def handle(reader: asyncio.StreamReader, writer: asyncio.StreamWriter) -> None:
        with contextlib.suppress(ConnectionError, asyncio.CancelledError):
            while data := await reader.read(65536):
                writer.write(data)
                await writer.drain()
        writer.close()

    server = await asyncio.start_server(handle, LOCAL, 0)
    try:
        yield int(server.sockets[0].getsockname()[1])
    finally:
        server.close()
        await server.wait_closed()


@contextlib.asynccontextmanager
async def proxied(
    forward: DirectionConfig, reverse: DirectionConfig | None = None, seed: int = 0
) -> AsyncIterator[tuple[NetemProxy, ControlServer]]:
    """An echo server behind a proxy with its control API, all on free ports."""
    async with echo_server() as port:
        config = ProxyConfig(
            upstream=Endpoint(host=LOCAL, port=port),
            client_to_upstream=forward,
            upstream_to_client=forward if reverse is None else reverse,
        )
        async with NetemProxy(config, seed=seed) as proxy, ControlServer(proxy) as api:
            yield proxy, api


@contextlib.asynccontextmanager
async def connected(
    proxy: NetemProxy,
) -> AsyncIterator[tuple[asyncio.StreamReader, asyncio.StreamWriter]]:
    reader, writer = await asyncio.open_connection(LOCAL, proxy.listen_port)
    try:
        yield reader, writer
    finally:
        writer.close()
        with contextlib.suppress(ConnectionError):
            await writer.wait_closed()


async def round_trip(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, payload: bytes = b"ping"
) -> float:
    loop = asyncio.get_running_loop()
    start = loop.time()
    writer.write(payload)
    await writer.drain()
    assert await reader.readexactly(len(payload)) == payload
    return loop.time() - start


async def median_round_trip(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, count: int = 3
) -> float:
    return statistics.median([await round_trip(reader, writer) for _ in range(count)])


def assert_about(measured: float, expected: float, slack: float = 0.4) -> None:
    """Never early (the proxy holds every chunk at least its delay); late within slack."""
    assert expected * 0.97 <= measured <= expected * (1.0 + slack) + 0.01, (measured, expected)
