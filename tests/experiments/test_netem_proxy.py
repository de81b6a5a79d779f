"""The netem proxy over real loopback sockets, its control API and its CLI parsing.

Wall-clock checks use generous tolerances (the proxy never releases early, so lower
bounds are firm; upper bounds allow a noisy machine) and the median of a few samples.
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import itertools
import json
import os
import re
import select
import signal
import socket
import statistics
import subprocess
import sys
from collections.abc import AsyncIterator, Awaitable
from pathlib import Path
from typing import Any, TypeVar

import httpx
import numpy as np
import pytest

from experiments import netem_command
from experiments.netem_proxy import (
    ChunkScheduler,
    ControlServer,
    DirectionConfig,
    Endpoint,
    NetemProxy,
    ProxyConfig,
    parse_duration,
    parse_endpoint,
    parse_percentage,
    parse_rate,
    validated,
)
from shared.delay import DelayModel, DelaySpec, OrderedLink
from shared.errors import InvalidParameter

LOCAL = "127.0.0.1"
REPO = Path(__file__).resolve().parents[2]
T = TypeVar("T")


# --------------------------------------------------------------------------- helpers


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


# --------------------------------------------------------------------------- the proxy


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


# --------------------------------------------------------------------------- scheduling


def test_scheduler_draws_from_delay_model_and_keeps_order() -> None:
    spec = DelaySpec(delay_s=0.05, jitter_s=0.04, correlation=0.25, distribution="normal")
    config = DirectionConfig(delay=spec)
    arrivals = [i * 0.001 for i in range(500)]
    scheduler = ChunkScheduler(config, delay_seed=11, loss_seed=12)
    releases = [scheduler.schedule(t, 100, config).release for t in arrivals]
    link = OrderedLink(DelayModel(spec, seed=11))
    assert releases == [link.arrival(t) for t in arrivals]
    assert all(b >= a for a, b in itertools.pairwise(releases))
    assert all(r >= t for r, t in zip(releases, arrivals, strict=True))
    raw_model = DelayModel(spec, seed=11)
    raw = [t + raw_model.sample() for t in arrivals]
    assert any(b < a for a, b in itertools.pairwise(raw)), "jitter should reorder raw"


def test_scheduler_rate_and_loss() -> None:
    capped = DirectionConfig(rate_bps=10_000.0)
    scheduler = ChunkScheduler(capped)
    releases = [scheduler.schedule(0.0, 1000, capped).release for _ in range(10)]
    assert releases == pytest.approx([0.1 * (i + 1) for i in range(10)])

    lost = DirectionConfig(delay=DelaySpec(delay_s=0.05), loss=1.0, loss_stall_s=0.25)
    stamp = ChunkScheduler(lost).schedule(1.0, 10, lost)
    assert stamp.lost and stamp.release == pytest.approx(1.3)

    some = DirectionConfig(loss=0.3)
    scheduler = ChunkScheduler(some, loss_seed=5)
    fraction = np.mean([scheduler.schedule(i, 10, some).lost for i in range(2000)])
    assert 0.25 < fraction < 0.35


# --------------------------------------------------------------------------- control API


def test_control_api_reports_and_changes_delay_mid_connection() -> None:
    async def body() -> None:
        link = direction(0.05, 0.0, distribution="normal")
        async with (
            proxied(link) as (proxy, api),
            httpx.AsyncClient(base_url=api.url, timeout=5.0) as http,
            connected(proxy) as (reader, writer),
        ):
            shown = (await http.get("/")).json()
            assert shown["client_to_upstream"]["delay"]["delay_s"] == 0.05
            assert shown["upstream_to_client"]["delay"]["distribution"] == "normal"
            assert shown["upstream"] == {"host": LOCAL, "port": proxy.config.upstream.port}

            assert_about(await median_round_trip(reader, writer), 0.1)
            patch = {"client_to_upstream": {"delay": {"delay_s": 0.2}}}
            reply = await http.post("/", json=patch)
            assert reply.status_code == 200, reply.text
            changed = reply.json()
            assert changed["client_to_upstream"]["delay"]["delay_s"] == 0.2
            assert changed["client_to_upstream"]["delay"]["distribution"] == "normal"
            assert changed["upstream_to_client"]["delay"]["delay_s"] == 0.05
            assert_about(await median_round_trip(reader, writer), 0.25)

            reply = await http.put("/", json={"upstream_to_client": {"rate_bps": 1e6}})
            assert reply.status_code == 200 and proxy.config.upstream_to_client.rate_bps == 1e6
            assert (await http.post("/", json=(await http.get("/")).json())).status_code == 200

            counters = (await http.get("/")).json()["counters"]
            assert counters["connections_total"] == counters["connections_active"] == 1
            for side in ("client_to_upstream", "upstream_to_client"):
                assert counters[side]["chunks"] == 6
                assert counters[side]["bytes_delivered"] == 6 * len(b"ping")
                assert counters[side]["mean_delay_s"] > 0.04
            assert counters["client_to_upstream"]["current_delay_s"] == pytest.approx(0.2)

    run(body())


BAD_UPDATES: list[tuple[str, bytes, str]] = [
    ("negative delay", b'{"client_to_upstream": {"delay": {"delay_s": -0.1}}}', "delay_s"),
    ("unknown distribution", b'{"upstream_to_client": {"delay": {"distribution": "x"}}}', "dist"),
    ("loss above one", b'{"client_to_upstream": {"loss": 1.5}}', "loss"),
    ("zero rate", b'{"client_to_upstream": {"rate_bps": 0}}', "rate_bps"),
    ("vanishing rate", b'{"client_to_upstream": {"rate_bps": 5e-324}}', "rate_bps"),
    ("a boolean delay", b'{"client_to_upstream": {"delay": {"delay_s": true}}}', "delay_s"),
    ("a string delay", b'{"client_to_upstream": {"delay": {"delay_s": "0.1"}}}', "delay_s"),
    ("nested too deeply", b"[" * 3000, "nested"),
    ("malformed JSON", b'{"client_to_upstream": ', "JSON"),
    ("not an object", b"[1, 2]", "object"),
    ("unknown key", b'{"sideways": {}}', "sideways"),
    ("unknown nested key", b'{"client_to_upstream": {"delay": {"lag": 1}}}', "lag"),
    ("moved upstream", b'{"upstream": {"host": "127.0.0.1", "port": 1}}', "upstream"),
]


def test_invalid_updates_get_400_and_change_nothing() -> None:
    async def body() -> None:
        async with (
            proxied(direction(0.01, 0.005)) as (proxy, api),
            httpx.AsyncClient(base_url=api.url, timeout=5.0) as http,
        ):
            before = proxy.config
            for name, payload, mention in BAD_UPDATES:
                reply = await http.post("/", content=payload)
                assert reply.status_code == 400, name
                assert reply.text.count("\n") == 1 and reply.text.endswith("\n"), name
                error = reply.json()["error"]
                assert isinstance(error, str) and mention in error, (name, error)
                assert proxy.config == before, name
            assert (await http.get("/")).json()["client_to_upstream"] == before.model_dump()[
                "client_to_upstream"
            ]
            assert (await http.get("/elsewhere")).status_code == 404
            assert (await http.delete("/")).status_code == 405

    run(body())


def test_control_api_answers_malformed_http_with_one_line_errors() -> None:
    async def raw(port: int, request: bytes) -> tuple[int, dict[str, Any]]:
        reader, writer = await asyncio.open_connection(LOCAL, port)
        writer.write(request)
        await writer.drain()
        response = await reader.read(-1)
        writer.close()
        head, _, body = response.partition(b"\r\n\r\n")
        return int(head.split(b" ")[1]), json.loads(body)

    async def body() -> None:
        async with proxied(direction()) as (_, api):
            status, reply = await raw(api.port, b"garbage\r\n\r\n")
            assert status == 400 and "request line" in reply["error"]
            status, reply = await raw(
                api.port, b"POST / HTTP/1.1\r\nContent-Length: 999999\r\n\r\n"
            )
            assert status == 413 and "larger" in reply["error"]
            status, reply = await raw(api.port, b"GET / HTTP/1.0\r\n\r\n")
            assert status == 200 and "counters" in reply

    run(body())


# --------------------------------------------------------------------------- validation


def test_negative_delay_and_unknown_distribution_are_rejected() -> None:
    with pytest.raises(InvalidParameter, match=r"delay\.delay_s: .*greater than or equal to 0"):
        validated(DirectionConfig, {"delay": {"delay_s": -0.1}})
    with pytest.raises(InvalidParameter, match=r"delay\.distribution: .*'normal'"):
        validated(DirectionConfig, {"delay": {"distribution": "gaussian"}})
    with pytest.raises(InvalidParameter, match=r"loss: .*less than or equal to 1"):
        validated(DirectionConfig, {"loss": 1.01})
    with pytest.raises(InvalidParameter, match="seed"):
        NetemProxy(ProxyConfig(upstream=Endpoint(host=LOCAL, port=9)), seed=-1)


@pytest.mark.parametrize(
    ("text", "seconds"),
    [
        ("150ms", 0.15),
        ("0.15s", 0.15),
        ("150", 0.15),
        ("1.2s", 1.2),
        ("2sec", 2.0),
        ("10msecs", 0.01),
        ("500us", 0.0005),
        ("0", 0.0),
        (" 20MS ", 0.02),
    ],
)
def test_parse_duration_accepts_tc_units(text: str, seconds: float) -> None:
    assert parse_duration(text) == pytest.approx(seconds)


@pytest.mark.parametrize("text", ["", "ms", "abc", "-5ms", "10 parsecs", "1e999s", "1.2.3s"])
def test_parse_duration_rejects_bad_values(text: str) -> None:
    with pytest.raises(InvalidParameter, match=r"duration|time unit"):
        parse_duration(text)


@pytest.mark.parametrize(
    ("text", "fraction"),
    [("25%", 0.25), ("0.25", 0.25), ("100%", 1.0), ("0", 0.0), ("1.5%", 0.015)],
)
def test_parse_percentage_accepts_percent_and_fraction(text: str, fraction: float) -> None:
    assert parse_percentage(text) == pytest.approx(fraction)


@pytest.mark.parametrize("text", ["25", "150%", "-1%", "x%", "5 percent", ""])
def test_parse_percentage_rejects_bad_values(text: str) -> None:
    with pytest.raises(InvalidParameter, match="percentage"):
        parse_percentage(text)


@pytest.mark.parametrize(
    ("text", "bytes_per_s"),
    [
        ("1mbit", 125_000.0),
        ("1Mbit", 125_000.0),
        ("500kbit", 62_500.0),
        ("100kbps", 100_000.0),
        ("8", 1.0),  # a bare rate is bits per second, as in tc
        ("1kibit", 128.0),
        ("1mibps", 1024.0**2),
        ("2.5gbit", 312_500_000.0),
    ],
)
def test_parse_rate_follows_tc_units(text: str, bytes_per_s: float) -> None:
    assert parse_rate(text) == pytest.approx(bytes_per_s)


@pytest.mark.parametrize("text", ["fast", "0kbit", "-1mbit", "10furlongs", "mbit"])
def test_parse_rate_rejects_bad_values(text: str) -> None:
    with pytest.raises(InvalidParameter, match="rate"):
        parse_rate(text)


def test_parse_endpoint() -> None:
    assert parse_endpoint("127.0.0.1:8000") == ("127.0.0.1", 8000)
    assert parse_endpoint("[::1]:9") == ("::1", 9)
    assert parse_endpoint("localhost:0", allow_port_zero=True) == ("localhost", 0)
    for bad in ["nohost", "h:70000", "h:0", ":80", "a:b:80"]:
        with pytest.raises(InvalidParameter, match=r"address|port"):
            parse_endpoint(bad)


# --------------------------------------------------------------------------- CLI


def parse_cli(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="ispace")
    netem_command.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["netem", "--upstream", "127.0.0.1:9", *argv])


def test_cli_options_build_both_directions() -> None:
    args = parse_cli(
        "--delay=150ms",
        "--jitter=20ms",
        "--correlation=25%",
        "--distribution=normal",
        "--rate=1mbit",
        "--loss=1%",
        "--reverse-delay=50ms",
        "--reverse-rate=none",
    )
    assert args.run is netem_command.run_command
    config = netem_command.config_from_args(args)
    forward, reverse = config.client_to_upstream, config.upstream_to_client
    assert forward.delay == DelaySpec(
        delay_s=0.15, jitter_s=0.02, correlation=0.25, distribution="normal"
    )
    assert forward.rate_bps == 125_000.0 and forward.loss == pytest.approx(0.01)
    assert reverse.delay.delay_s == 0.05 and reverse.delay.jitter_s == 0.02
    assert reverse.delay.distribution == "normal" and reverse.rate_bps is None
    assert reverse.loss == forward.loss and reverse.loss_stall_s == 0.2
    symmetric = netem_command.config_from_args(parse_cli("--delay=40ms"))
    assert symmetric.client_to_upstream == symmetric.upstream_to_client


@pytest.mark.parametrize(
    ("argv", "mention"),
    [
        (["--delay=-5ms"], "negative"),
        (["--distribution=gaussian"], "distribution"),
        (["--reverse-distribution=x"], "distribution"),
        (["--loss=2"], "percentage"),
        (["--reverse-jitter=61s"], "jitter_s"),
        (["--rate=fast"], "rate"),
    ],
)
def test_cli_rejects_bad_options(argv: list[str], mention: str) -> None:
    with pytest.raises(InvalidParameter, match=mention):
        netem_command.config_from_args(parse_cli(*argv))


def test_cli_prints_addresses_serves_control_and_stops_on_ctrl_c() -> None:
    command = [sys.executable, "-m", "experiments.netem_command", "--upstream", "127.0.0.1:9"]
    process = subprocess.Popen(
        [*command, "--delay", "30ms", "--reverse-delay", "10ms"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert process.stdout is not None
        ready, _, _ = select.select([process.stdout], [], [], 20.0)
        assert ready, "the command printed nothing"
        line = process.stdout.readline()
        match = re.search(r"listening on 127\.0\.0\.1:(\d+) .* control (http://\S+)", line)
        assert match, line
        shown = httpx.get(match.group(2), timeout=5.0).json()
        assert shown["client_to_upstream"]["delay"]["delay_s"] == 0.03
        assert shown["upstream_to_client"]["delay"]["delay_s"] == 0.01
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=5.0) == 130
        assert process.stderr is not None and "Traceback" not in process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=5.0)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()
