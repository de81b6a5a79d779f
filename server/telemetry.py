"""Telemetry for dashboards: the newest status and camera frame, never a queue.

The control loop only ever *offers* an update: it overwrites one slot per client and
wakes that client's sender task, so it costs the loop the same whether a browser is
fast, slow or gone. Each client's sender sends the newest status and frame it finds,
and whatever was overwritten meanwhile is dropped (counted), never queued. Updates are
rate-limited once for all clients (status at ``status_hz``, frames at ``frame_hz``), so
the status JSON is built once per tick however many browsers watch.
"""

from __future__ import annotations

import json
from collections.abc import Callable
from typing import Any

from server.peers import Outbox


class TelemetryClient(Outbox):
    """One dashboard connection: a slot for the newest status and one for the newest
    frame, sent by its own pump under the outbox's send deadline."""

    def offer_status(self, text: str) -> None:
        self.put_latest("status", text)

    def offer_frame(self, jpeg: bytes) -> None:
        self.put_latest("frame", jpeg)


class TelemetryHub:
    """Rate-limits updates and hands them to every connected client."""

    def __init__(self, status_hz: float = 10.0, frame_hz: float = 5.0) -> None:
        if not (status_hz > 0 and frame_hz > 0):
            raise ValueError("telemetry rates must be positive")
        self.status_period_s = 1.0 / status_hz
        self.frame_period_s = 1.0 / frame_hz
        self.clients: set[TelemetryClient] = set()
        self._last_status = float("-inf")
        self._last_frame = float("-inf")

    def add(self, client: TelemetryClient) -> None:
        self.clients.add(client)
        self._last_status = self._last_frame = float("-inf")  # greet it at once

    def remove(self, client: TelemetryClient) -> None:
        self.clients.discard(client)

    def publish(
        self, now: float, status: Callable[[], dict[str, Any]], jpeg: bytes | None = None
    ) -> None:
        """Offer the status (built only if a client is due one) and the frame, if due."""
        if not self.clients:
            return
        if now - self._last_status >= self.status_period_s:
            self._last_status = now
            text = json.dumps(status(), allow_nan=False, separators=(",", ":"))
            for client in self.clients:
                client.offer_status(text)
        if jpeg is not None and now - self._last_frame >= self.frame_period_s:
            self._last_frame = now
            for client in self.clients:
                client.offer_frame(jpeg)
