"""The control API: read and change a running proxy's settings over HTTP, like
toxiproxy's.

- ``GET /``: the settings and the counters, as ``NetemProxy.snapshot`` gives them.
- ``POST /`` or ``PUT /`` with a JSON object of the same shape, partial or whole:
  the settings after the change (200), or ``{"error": "..."}`` with 400 and nothing
  changed. ``counters`` in the body is ignored, so what ``GET /`` gave can be posted back.
- Anything else: ``{"error": "..."}`` with 404, 405, 408 (a body that took too long)
  or 413 (a body over ``CONTROL_MAX_BODY_BYTES``).

Only its own callers, never a web page: a page can make a browser send a ``text/plain``
POST anywhere without asking (no CORS preflight), and a DNS name rebound to 127.0.0.1
carries the page's name as ``Host``. So every request is refused (403) whose ``Host``
is a name other than ``localhost`` or the name the API was bound to (an IP literal
cannot be rebound), or whose ``Origin``, when there is one, is not the API's own
(``http://`` + its ``Host``); and a change must be ``Content-Type: application/json``
(415), which a page cannot send cross-site without a preflight this API never answers.

Every answer is one line of compact JSON and closes the connection. The app is served
by uvicorn as one more task of the proxy's event loop, so a change reaches the pumps
with no locking: both run on the same thread.
"""

from __future__ import annotations

import asyncio
import contextlib
import ipaddress
import json
import logging
import socket
import sys
from collections.abc import Iterator, Mapping
from typing import Any, Self

import uvicorn
from fastapi import FastAPI, Request
from fastapi.responses import Response
from starlette.exceptions import HTTPException as StarletteHTTPException

from netem.proxy import NetemProxy
from netem.units import format_address
from shared.errors import InvalidParameter

log = logging.getLogger(__name__)

MAX_CONTROL_CONNECTIONS = 16
"""Requests served at once; uvicorn answers 503 beyond that."""
CONTROL_REQUEST_TIMEOUT_S = 5.0
"""How long a request may take to send its body."""
CONTROL_MAX_BODY_BYTES = 64 * 1024
SHUTDOWN_GRACE_S = 1
"""How long ``stop`` lets an unfinished request run before uvicorn cancels it."""
ALLOWED_METHODS = "GET, POST, PUT"


class OneLineJSON(Response):
    """Compact JSON and a newline, so a terminal or a log shows one line per answer.

    ``Connection: close`` on every answer, as the control API has always done: a
    pooled client (httpx in the tests, the demo's launcher) then never reuses a
    connection that the server is closing for idleness between two rare requests.
    """

    media_type = "application/json"

    def __init__(
        self, content: Any, status_code: int = 200, headers: Mapping[str, str] | None = None
    ) -> None:
        super().__init__(content, status_code, {**(headers or {}), "Connection": "close"})

    def render(self, content: Any) -> bytes:
        return json.dumps(content, separators=(",", ":")).encode() + b"\n"


class ControlError(Exception):
    """A request the control API refuses, with the status to answer."""

    def __init__(self, status: int, message: str) -> None:
        super().__init__(message)
        self.status = status
        self.message = message


def control_app(
    proxy: NetemProxy,
    request_timeout_s: float = CONTROL_REQUEST_TIMEOUT_S,
    host: str = "127.0.0.1",
) -> FastAPI:
    """The ASGI app for ``proxy``; without a server, so tests can drive it in process.
    ``host`` is the address it is served on: a ``Host`` of that name is its own."""
    # No /docs or /openapi.json: the API is the one resource below, and tools address
    # the proxy's control URL as it is.
    app = FastAPI(title="netem control", docs_url=None, redoc_url=None, openapi_url=None)

    # One route for all three methods: Starlette would otherwise answer a DELETE with
    # the Allow header of whichever route it tried first.
    @app.api_route("/", methods=["GET", "POST", "PUT"], response_class=OneLineJSON)
    async def settings(request: Request) -> OneLineJSON:
        check_caller(request, host)
        if request.method == "GET":
            return OneLineJSON(proxy.snapshot())
        check_json(request)
        body = await _body(request, request_timeout_s)
        try:
            proxy.update(decode_json_body(body))
        except InvalidParameter as err:
            raise ControlError(400, str(err)) from None
        return OneLineJSON(proxy.snapshot())

    @app.exception_handler(ControlError)
    async def refused(request: Request, exc: ControlError) -> OneLineJSON:
        return OneLineJSON({"error": exc.message}, exc.status)

    @app.exception_handler(StarletteHTTPException)
    async def routing(request: Request, exc: StarletteHTTPException) -> OneLineJSON:
        # The router's own refusals, worded as the control API words its errors.
        if exc.status_code == 404:
            return OneLineJSON({"error": f"no such resource {request.url.path!r}; use /"}, 404)
        if exc.status_code == 405:
            return OneLineJSON({"error": "use GET, POST or PUT"}, 405, {"Allow": ALLOWED_METHODS})
        return OneLineJSON({"error": str(exc.detail)}, exc.status_code, exc.headers)

    return app


LOCAL_NAMES = frozenset({"localhost"})


def _host_name(value: str) -> str:
    """The name in a ``Host`` value (``name``, ``name:port``, ``[v6]:port``), lower-case."""
    value = value.strip().lower()
    if value.startswith("["):
        return value[1 : value.find("]")] if "]" in value else value
    return value.rsplit(":", 1)[0] if value.count(":") == 1 else value


def _is_ip(name: str) -> bool:
    try:
        ipaddress.ip_address(name)
    except ValueError:
        return False
    return True


def check_caller(request: Request, bound: str) -> None:
    """403 for a request a web page made: a ``Host`` that names another site (DNS
    rebinding), or an ``Origin`` other than the API's own. A request without either
    header (curl, httpx, the launcher) is no browser's, and passes."""
    host = request.headers.get("host")
    if host is not None:
        name = _host_name(host)
        if not (_is_ip(name) or name in LOCAL_NAMES or name == bound.lower()):
            raise ControlError(
                403,
                f"the Host {host[:100]!r} is not this control API's: use its address "
                f"(an IP, localhost or {bound})",
            )
    origin = request.headers.get("origin")
    if origin is not None and (host is None or origin.lower() != f"http://{host.lower()}"):
        raise ControlError(
            403,
            f"a request from the Origin {origin[:100]!r} is refused: the control API "
            "takes requests from its own callers only, never a web page's",
        )


def check_json(request: Request) -> None:
    """415 unless the body says it is JSON: a page's cross-site POST can only be a
    form or ``text/plain`` without a preflight (which nothing here answers)."""
    media = request.headers.get("content-type", "").split(";", 1)[0].strip().lower()
    if media != "application/json":
        shown = media or "none"
        raise ControlError(
            415, f"send the settings as Content-Type: application/json (got {shown[:100]})"
        )


async def _body(request: Request, timeout_s: float) -> bytes:
    """The request body, at most ``CONTROL_MAX_BODY_BYTES``, within ``timeout_s``.

    An announced size is refused before anything is read; a chunked body is counted as
    it arrives, since uvicorn buffers what the app has not read yet.
    """
    declared = request.headers.get("content-length", "")
    if declared.isdigit() and int(declared) > CONTROL_MAX_BODY_BYTES:
        raise ControlError(413, f"the body is larger than {CONTROL_MAX_BODY_BYTES} bytes")
    body = bytearray()
    try:
        async with asyncio.timeout(timeout_s):
            async for chunk in request.stream():
                body += chunk
                if len(body) > CONTROL_MAX_BODY_BYTES:
                    raise ControlError(
                        413, f"the body is larger than {CONTROL_MAX_BODY_BYTES} bytes"
                    )
    except TimeoutError:
        raise ControlError(408, "the request took too long") from None
    return bytes(body)


def decode_json_body(body: bytes) -> object:
    """The JSON value of a body, or a 400 ``ControlError`` saying what is wrong."""
    try:
        return json.loads(body.decode("utf-8"))
    except (UnicodeDecodeError, json.JSONDecodeError) as err:
        raise ControlError(400, f"malformed JSON: {err}") from None
    except RecursionError:
        raise ControlError(400, "malformed JSON: nested too deeply") from None
    except ValueError:  # an integer of more digits than Python converts (4300)
        limit = sys.get_int_max_str_digits()
        raise ControlError(400, f"malformed JSON: a number of more than {limit} digits") from None


class _EmbeddedServer(uvicorn.Server):
    """uvicorn as one task of someone else's event loop: signals stay with the loop's
    owner (``asyncio.run`` turns Ctrl-C into a cancellation that closes the proxy
    too), where uvicorn would take SIGINT and SIGTERM for itself."""

    @contextlib.contextmanager
    def capture_signals(self) -> Iterator[None]:
        yield


class ControlServer:
    """Serves ``control_app(proxy)`` on ``host:port`` (0 picks a free port) in the
    running event loop; ``async with ControlServer(proxy) as api`` or ``start``/``stop``.
    """

    def __init__(self, proxy: NetemProxy, host: str = "127.0.0.1", port: int = 0) -> None:
        self._proxy = proxy
        self._host = host
        self._port = port
        self._socket: socket.socket | None = None
        self._server: _EmbeddedServer | None = None
        self._task: asyncio.Task[None] | None = None

    async def __aenter__(self) -> Self:
        await self.start()
        return self

    async def __aexit__(self, *exc: object) -> None:
        await self.stop()

    async def start(self) -> None:
        """Bind and serve; ``InvalidParameter`` if the address is unusable."""
        # The socket is bound here rather than by uvicorn, so a bad address is one
        # InvalidParameter (uvicorn would log it and sys.exit) and port 0 is known at once.
        self._socket = _listening_socket(self._host, self._port)
        config = uvicorn.Config(
            control_app(self._proxy, host=self._host),
            http="h11",
            ws="none",
            lifespan="off",
            log_config=None,  # leave the process's logging as its owner set it up
            access_log=False,
            server_header=False,
            limit_concurrency=MAX_CONTROL_CONNECTIONS,
            timeout_graceful_shutdown=SHUTDOWN_GRACE_S,
        )
        self._server = _EmbeddedServer(config)
        self._task = asyncio.create_task(self._server.serve(sockets=[self._socket]))
        # Startup is a few loop turns (no lifespan, the socket exists); waiting for it
        # makes a failure surface here and not at stop().
        while not self._server.started and not self._task.done():
            await asyncio.sleep(0.001)
        if self._task.done():
            self._task.result()
            raise RuntimeError("the control server stopped as it started")

    async def stop(self) -> None:
        """Stop serving; requests still running get ``SHUTDOWN_GRACE_S``."""
        if self._server is None or self._task is None:
            return
        self._server.should_exit = True
        await self._task
        self._server = self._task = None
        if self._socket is not None:
            self._socket.close()  # uvicorn closes it too; this covers a failed start
            self._socket = None

    @property
    def host(self) -> str:
        return self._host

    @property
    def port(self) -> int:
        """The bound port (the one the OS picked when 0 was asked for)."""
        if self._socket is None:
            raise RuntimeError("the control server is not started")
        return int(self._socket.getsockname()[1])

    @property
    def url(self) -> str:
        return f"http://{format_address(self._host, self.port)}/"


def _listening_socket(host: str, port: int) -> socket.socket:
    """A listening TCP socket on the first address ``host`` resolves to."""
    try:
        family, _, _, _, address = socket.getaddrinfo(
            host, port, type=socket.SOCK_STREAM, flags=socket.AI_PASSIVE
        )[0]
        return socket.create_server(address[:2], family=family)
    except OSError as err:
        where = format_address(host, port)
        raise InvalidParameter(f"cannot listen on {where}: {err.strerror or err}") from None
