"""The control API: over a real socket (uvicorn in the proxy's loop) and in process."""

from __future__ import annotations

import asyncio
import contextlib
import json
from collections.abc import AsyncIterator
from typing import Any

import httpx
import pytest

from netem.control import CONTROL_MAX_BODY_BYTES, ControlServer, control_app
from netem.proxy import NetemProxy
from netem.units import Endpoint, ProxyConfig
from shared.errors import InvalidParameter
from tests.netem.links import (
    LOCAL,
    assert_about,
    connected,
    direction,
    median_round_trip,
    proxied,
    run,
)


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
    # Past Python's 4300 digits an int is a ValueError, not a JSONDecodeError: it was a 500.
    ("a 5000-digit integer", b'{"client_to_upstream": {"loss": ' + b"9" * 5000 + b"}}", "digits"),
    (
        "a 4000-digit delay",
        b'{"client_to_upstream": {"delay": {"delay_s": 1' + b"0" * 4000 + b"}}}",
        "delay_s",
    ),
    ("an infinite delay", b'{"client_to_upstream": {"delay": {"delay_s": 1e999}}}', "delay_s"),
]
JSON = {"Content-Type": "application/json"}


def test_invalid_updates_get_400_and_change_nothing() -> None:
    async def body() -> None:
        async with (
            proxied(direction(0.01, 0.005)) as (proxy, api),
            httpx.AsyncClient(base_url=api.url, timeout=5.0) as http,
        ):
            before = proxy.config
            for name, payload, mention in BAD_UPDATES:
                reply = await http.post("/", content=payload, headers=JSON)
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


async def raw(port: int, request: bytes) -> tuple[int, bytes, bytes]:
    """Send bytes as they are; (status, head, body) of the answer, read to EOF."""
    reader, writer = await asyncio.open_connection(LOCAL, port)
    writer.write(request)
    await writer.drain()
    response = await reader.read(-1)
    writer.close()
    head, _, body = response.partition(b"\r\n\r\n")
    return int(head.split(b" ")[1]), head.lower(), body


def test_control_api_answers_malformed_http_and_closes() -> None:
    async def body() -> None:
        async with proxied(direction()) as (_, api):
            # Malformed HTTP is refused by the HTTP stack itself (plain text, not JSON).
            status, head, _ = await raw(api.port, b"garbage\r\n\r\n")
            assert status == 400 and b"connection: close" in head
            # An announced body over the limit is refused before it is read.
            status, _, reply = await raw(
                api.port,
                b"POST / HTTP/1.1\r\nHost: 127.0.0.1\r\nContent-Type: application/json\r\n"
                b"Content-Length: 999999\r\n\r\n",
            )
            assert status == 413 and "larger" in json.loads(reply)["error"]
            status, head, reply = await raw(api.port, b"GET / HTTP/1.0\r\n\r\n")
            assert status == 200 and "counters" in json.loads(reply)
            assert b"content-type: application/json" in head
            # One request per connection: even HTTP/1.1 gets its answer and EOF.
            status, head, reply = await raw(api.port, b"GET / HTTP/1.1\r\nHost: localhost\r\n\r\n")
            assert status == 200 and b"connection: close" in head and reply.count(b"\n") == 1

    run(body())


def test_control_server_refuses_an_unusable_address() -> None:
    async def body() -> None:
        proxy = NetemProxy(ProxyConfig(upstream=Endpoint(host=LOCAL, port=9)))
        async with ControlServer(proxy) as api:
            taken = api.port
            with pytest.raises(InvalidParameter, match="cannot listen"):
                await ControlServer(proxy, LOCAL, taken).start()
        with pytest.raises(InvalidParameter, match="cannot listen"):
            await ControlServer(proxy, "no-such-host.invalid", 0).start()

    run(body())


# --------------------------------------------------------------------------- in process


@contextlib.asynccontextmanager
async def in_process(
    timeout_s: float = 5.0,
) -> AsyncIterator[tuple[NetemProxy, httpx.AsyncClient]]:
    """The control app over an ASGI transport: no socket, no uvicorn."""
    proxy = NetemProxy(ProxyConfig(upstream=Endpoint(host=LOCAL, port=9)))
    transport = httpx.ASGITransport(app=control_app(proxy, request_timeout_s=timeout_s))
    async with httpx.AsyncClient(transport=transport, base_url="http://127.0.0.1:9001") as http:
        yield proxy, http


def test_every_answer_is_one_line_json_and_closes() -> None:
    async def body() -> None:
        async with in_process() as (proxy, http):
            for reply in (
                await http.get("/"),
                await http.post("/", json={"client_to_upstream": {"loss": 0.5}}),
                await http.post("/", content=b"{", headers=JSON),
                await http.post("/", content=b"{}", headers={"Content-Type": "text/plain"}),
                await http.get("/elsewhere"),
                await http.delete("/"),
            ):
                assert reply.headers["content-type"] == "application/json", reply
                assert reply.headers["connection"] == "close", reply
                assert reply.text.count("\n") == 1 and reply.text.endswith("\n"), reply
            assert proxy.config.client_to_upstream.loss == 0.5
            reply = await http.delete("/")
            assert reply.status_code == 405 and reply.headers["allow"] == "GET, POST, PUT"
            assert reply.json() == {"error": "use GET, POST or PUT"}
            reply = await http.get("/elsewhere")
            assert reply.json() == {"error": "no such resource '/elsewhere'; use /"}

    run(body())


def test_a_chunked_body_is_counted_as_it_arrives() -> None:
    async def chunks(total: int) -> AsyncIterator[bytes]:
        for _ in range(total // 1024):
            yield b" " * 1024

    async def body() -> None:
        async with in_process() as (proxy, http):
            before = proxy.config
            reply = await http.post(
                "/", content=chunks(CONTROL_MAX_BODY_BYTES + 4096), headers=JSON
            )
            assert reply.status_code == 413 and "larger" in reply.json()["error"]
            assert proxy.config == before
            small = json.dumps({"upstream_to_client": {"loss": 0.25}}).encode()

            async def one() -> AsyncIterator[bytes]:
                yield small

            assert (await http.put("/", content=one(), headers=JSON)).status_code == 200
            assert proxy.config.upstream_to_client.loss == 0.25

    run(body())


def test_a_body_that_takes_too_long_gets_408() -> None:
    async def slow() -> AsyncIterator[bytes]:
        yield b'{"client_to_upstream": '
        await asyncio.sleep(1.0)
        yield b"{}}"

    async def body() -> None:
        async with in_process(timeout_s=0.1) as (_, http):
            reply = await http.post("/", content=slow(), headers=JSON)
            assert reply.status_code == 408 and reply.json() == {
                "error": "the request took too long"
            }

    run(body())


def test_the_snapshot_is_the_proxys() -> None:
    async def body() -> None:
        async with in_process() as (proxy, http):
            shown: dict[str, Any] = (await http.get("/")).json()
            assert shown == json.loads(json.dumps(proxy.snapshot()))
            members = {"upstream", "client_to_upstream", "upstream_to_client", "counters"}
            assert set(shown) == members

    run(body())


# ------------------------------------------------------------------ cross-site requests


def test_a_cross_site_request_changes_nothing() -> None:
    """A web page can make a browser POST text/plain to any address (no preflight), and
    a DNS name rebound to 127.0.0.1 carries the page's Host; such a POST set a 5 s
    delay (200). Host and Origin are checked, and a change must say it is JSON."""

    async def body() -> None:
        async with (
            proxied(direction(0.01)) as (proxy, api),
            httpx.AsyncClient(base_url=api.url, timeout=5.0) as http,
        ):
            before = proxy.config
            own = f"http://127.0.0.1:{api.port}"
            patch = b'{"client_to_upstream": {"delay": {"delay_s": 5}}}'
            evil = {"Origin": "http://evil.example", "Content-Type": "text/plain"}
            refusals = [
                ({**evil, "Host": f"evil.example:{api.port}"}, 403, "Host"),
                (evil, 403, "Origin"),
                ({"Origin": "http://evil.example", **JSON}, 403, "Origin"),
                ({"Origin": "null", **JSON}, 403, "Origin"),
                ({"Origin": f"http://localhost:{api.port}", **JSON}, 403, "Origin"),
                ({"Host": f"rebound.example:{api.port}", **JSON}, 403, "Host"),
                ({"Content-Type": "text/plain"}, 415, "application/json"),
                ({"Content-Type": "application/x-www-form-urlencoded"}, 415, "application/json"),
                ({}, 415, "application/json"),
            ]
            for headers, status, mention in refusals:
                reply = await http.post("/", content=patch, headers=headers)
                assert reply.status_code == status, (headers, reply.text)
                assert mention in reply.json()["error"], (headers, reply.text)
                assert proxy.config == before, headers
            # A read from a foreign page is refused as well (a rebound name could read it).
            reply = await http.get("/", headers={"Host": f"evil.example:{api.port}"})
            assert reply.status_code == 403
            # Its own origin, an IP literal or localhost as Host, and JSON: as before.
            for headers in (
                {"Origin": own, **JSON},
                {
                    "Host": f"localhost:{api.port}",
                    "Content-Type": "application/json; charset=utf-8",
                },
                JSON,
            ):
                reply = await http.post("/", content=patch, headers=headers)
                assert reply.status_code == 200, (headers, reply.text)
            assert proxy.config.client_to_upstream.delay.delay_s == 5

    run(body())
