"""The Foxglove gate's rules (server.viz.gate): the token, the Origin, loopback; and the
gate itself in front of a stand-in backend: what passes is relayed byte for byte."""

from __future__ import annotations

import socket
import threading

import pytest

from server.viz.gate import FoxgloveGate, Refusal, check_request, is_loopback, own_origins

ORIGINS = own_origins("127.0.0.1", [8000, 8765]) | {"https://app.foxglove.dev"}


def request(target: str = "/", **headers: str) -> bytes:
    lines = [f"GET {target} HTTP/1.1", "Host: 127.0.0.1:8765", "Upgrade: websocket"]
    lines += [f"{name.replace('_', '-')}: {value}" for name, value in headers.items()]
    return ("\r\n".join(lines) + "\r\n\r\n").encode()


@pytest.mark.parametrize(
    "head",
    [
        request("/?token=s3cret"),
        request("/", Authorization="Bearer s3cret"),
        request("/?token=s3cret", Origin="http://127.0.0.1:8000"),
        request("/?token=s3cret", Origin="http://localhost:8765"),
        request("/?token=s3cret", Origin="https://app.foxglove.dev"),
        request("/?token=s3cret", Origin="HTTPS://APP.FOXGLOVE.DEV"),
    ],
)
def test_what_passes(head: bytes) -> None:
    check_request(head, "s3cret", ORIGINS)


@pytest.mark.parametrize(
    ("head", "status"),
    [
        (request("/"), 401),
        (request("/?token=wrong"), 401),
        (request("/?token="), 401),
        (request("/", Authorization="Bearer wrong"), 401),
        (request("/?token=s3cret", Origin="http://evil.example"), 403),
        (request("/?token=s3cret", Origin="null"), 403),
        (request("/?token=s3cret", Origin="http://127.0.0.1:9999"), 403),
        (b"POST / HTTP/1.1\r\n\r\n", 400),
    ],
)
def test_what_is_refused(head: bytes, status: int) -> None:
    with pytest.raises(Refusal) as refused:
        check_request(head, "s3cret", ORIGINS)
    assert refused.value.status == status
    assert "s3cret" not in refused.value.why


def test_an_empty_token_lets_no_one_in() -> None:
    with pytest.raises(Refusal):
        check_request(request("/?token="), "", ORIGINS)


@pytest.mark.parametrize(
    ("host", "loopback"),
    [
        ("127.0.0.1", True),
        ("127.4.5.6", True),
        ("::1", True),
        ("[::1]", True),
        ("localhost", True),
        ("0.0.0.0", False),
        ("::", False),
        ("192.168.1.2", False),
        ("example.org", False),
    ],
)
def test_loopback(host: str, loopback: bool) -> None:
    assert is_loopback(host) is loopback


def test_the_gate_relays_what_passes_and_answers_what_does_not() -> None:
    backend = socket.create_server(("127.0.0.1", 0))
    got: list[bytes] = []

    def echo_once() -> None:
        conn, _ = backend.accept()
        with conn:
            data = conn.recv(65536)
            got.append(data)
            conn.sendall(b"HTTP/1.1 101 Switching Protocols\r\n\r\nhello")

    thread = threading.Thread(target=echo_once, daemon=True)
    thread.start()
    gate = FoxgloveGate("127.0.0.1", 0, backend.getsockname(), "s3cret")
    try:
        with socket.create_connection(("127.0.0.1", gate.port), timeout=10) as c:
            c.sendall(request("/", Origin="http://evil.example", Authorization="Bearer s3cret"))
            answer = c.makefile("rb").read()
        assert answer.startswith(b"HTTP/1.1 403 ") and b"evil.example" in answer
        head = request("/?token=s3cret")
        with socket.create_connection(("127.0.0.1", gate.port), timeout=10) as c:
            c.sendall(head)
            answer = c.makefile("rb").read()
        assert answer == b"HTTP/1.1 101 Switching Protocols\r\n\r\nhello"
        thread.join(timeout=10)
        assert got == [head]  # unchanged
    finally:
        gate.close()
        backend.close()
