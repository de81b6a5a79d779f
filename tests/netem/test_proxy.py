"""The netem proxy over real loopback sockets: bytes, delay, jitter, loss, rate, caps."""

from __future__ import annotations

import asyncio
import contextlib
import socket

import numpy as np
import pytest

from netem.proxy import NetemProxy
from netem.units import Endpoint, ProxyConfig, parse_rate
from shared.errors import InvalidParameter
from tests.netem.links import (
    LOCAL,
    assert_about,
    connected,
    direction,
    echo_server,
    median_round_trip,
    proxied,
    round_trip,
    run,
)


async def exchange(
    reader: asyncio.StreamReader, writer: asyncio.StreamWriter, data: bytes
) -> bytes:
    """Send ``data`` in pieces, half-close, and read everything until the echo's EOF."""

    async def send() -> None:
        for i in range(0, len(data), 7000):
            writer.write(data[i : i + 7000])
            await writer.drain()
        writer.write_eof()

    sender = asyncio.create_task(send())
    received = await reader.read(-1)
    await sender
    return received


def test_bytes_arrive_intact_in_order_and_eof_is_passed_on() -> None:
    data = np.random.default_rng(7).bytes(400_000)

    async def body() -> None:
        link = direction(0.005, 0.004, distribution="normal")
        async with proxied(link) as (proxy, _), connected(proxy) as (reader, writer):
            assert await exchange(reader, writer, data) == data
        counters = proxy.counters
        for side in (counters.client_to_upstream, counters.upstream_to_client):
            assert side.bytes_received == side.bytes_delivered == len(data)
            assert side.chunks >= 2 and side.lost_chunks == 0

    run(body())


def test_constant_delay_is_applied_per_direction() -> None:
    async def measure(forward: float, reverse: float) -> float:
        async with (
            proxied(direction(forward), direction(reverse)) as (proxy, _),
            connected(proxy) as (reader, writer),
        ):
            return await median_round_trip(reader, writer)

    async def body() -> None:
        assert_about(await measure(0.1, 0.0), 0.1)
        assert_about(await measure(0.0, 0.1), 0.1)
        assert_about(await measure(0.1, 0.1), 0.2)

    run(body())


def test_jitter_never_reorders_bytes() -> None:
    records = b"".join(b"%05d\n" % i for i in range(150))

    async def body() -> None:
        link = direction(0.03, 0.025, distribution="uniform")
        async with proxied(link, seed=3) as (proxy, _), connected(proxy) as (reader, writer):

            async def send() -> None:
                for i in range(0, len(records), 6):
                    writer.write(records[i : i + 6])
                    await writer.drain()
                    await asyncio.sleep(0.002)  # separate chunks, each with its own delay
                writer.write_eof()

            sender = asyncio.create_task(send())
            assert await reader.read(-1) == records
            await sender
            assert proxy.counters.client_to_upstream.chunks > 50

    run(body())


def test_loss_is_a_stall_not_missing_bytes() -> None:
    async def body() -> None:
        lossy = direction(loss=1.0, loss_stall_s=0.1)
        async with (
            proxied(lossy, direction()) as (proxy, _),
            connected(proxy) as (reader, writer),
        ):
            assert_about(await round_trip(reader, writer), 0.1)
        assert proxy.counters.client_to_upstream.lost_chunks == 1
        assert proxy.counters.upstream_to_client.lost_chunks == 0

    run(body())


def test_rate_cap_spreads_a_burst() -> None:
    data = bytes(20_000)

    async def body() -> None:
        capped = direction(rate_bps=parse_rate("800kbit"))  # 100 kB/s -> 0.2 s
        async with (
            proxied(capped, direction()) as (proxy, _),
            connected(proxy) as (reader, writer),
        ):
            loop = asyncio.get_running_loop()
            start = loop.time()
            assert await exchange(reader, writer, data) == data
            assert_about(loop.time() - start, 0.2, slack=0.6)

    run(body())


def test_unreachable_upstream_closes_the_client() -> None:
    with socket.socket() as probe:
        probe.bind((LOCAL, 0))
        dead_port = probe.getsockname()[1]

    async def body() -> None:
        config = ProxyConfig(upstream=Endpoint(host=LOCAL, port=dead_port))
        async with NetemProxy(config) as proxy, connected(proxy) as (reader, _):
            with contextlib.suppress(ConnectionError):
                assert await reader.read() == b""

    run(body())


def test_connections_beyond_the_cap_are_closed_and_the_others_served() -> None:
    async def body() -> None:
        async with echo_server() as port:
            config = ProxyConfig(upstream=Endpoint(host=LOCAL, port=port))
            async with (
                NetemProxy(config, max_connections=2) as proxy,
                connected(proxy) as (r1, w1),
                connected(proxy),
            ):
                await asyncio.sleep(0.05)  # both are being served
                async with connected(proxy) as (r3, _):
                    with contextlib.suppress(ConnectionError):
                        assert await asyncio.wait_for(r3.read(), 5) == b""
                w1.write(b"still here")
                await w1.drain()
                assert await asyncio.wait_for(r1.readexactly(10), 5) == b"still here"

    run(body())


def test_a_negative_seed_or_no_connections_is_refused() -> None:
    config = ProxyConfig(upstream=Endpoint(host=LOCAL, port=9))
    with pytest.raises(InvalidParameter, match="seed"):
        NetemProxy(config, seed=-1)
    with pytest.raises(InvalidParameter, match="at least 1"):
        NetemProxy(config, max_connections=0)
