"""uvicorn's WebSocket protocol with a bounded send path, so that a peer that stops
reading is found in seconds, not minutes.

A socket's send buffer grows (Linux autotuning) to 4 MB on loopback: a dashboard that
stops reading would absorb some 90 s of frames before the server's send ever waited,
and only then could the outbox's deadline (``server.peers``) see it. So each
connection's kernel send buffer and asyncio's write buffer are capped. And once the
application has finished with a connection, a close that cannot flush (the peer reads
nothing) is cut short after ``CLOSE_ABORT_S``, so a stalled socket does not linger.
"""

from __future__ import annotations

import asyncio
import contextlib
import socket
from typing import Any

from uvicorn.protocols.websockets.websockets_sansio_impl import WebSocketsSansIOProtocol

SEND_BUFFER_BYTES = 128 * 1024  # the kernel's, per connection
WRITE_HIGH_WATER_BYTES = 64 * 1024  # asyncio's, above which a send waits
CLOSE_ABORT_S = 2.0  # after the application is done, a close may take this long


class BoundedWebSocketProtocol(WebSocketsSansIOProtocol):
    def connection_made(self, transport: asyncio.BaseTransport) -> None:
        sock: socket.socket | None = transport.get_extra_info("socket")
        if sock is not None:
            with contextlib.suppress(OSError):
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, SEND_BUFFER_BYTES)
        if isinstance(transport, asyncio.WriteTransport):
            transport.set_write_buffer_limits(high=WRITE_HIGH_WATER_BYTES)
        super().connection_made(transport)

    async def run_asgi(self) -> None:
        await super().run_asgi()
        # The application is done with the connection; a peer that reads nothing would
        # keep it open for as long as it has data to flush.
        self.loop.call_later(CLOSE_ABORT_S, self._abort_if_open)

    def _abort_if_open(self, *_: Any) -> None:
        if not self.transport.is_closing() or self.transport.get_write_buffer_size():
            self.transport.abort()
