"""Outbound messages to one WebSocket peer: a bounded outbox and its own sender task.

The frame loop must never wait on a peer. A peer that stops reading (a stalled or
hostile client, or a Wi-Fi link that has gone quiet) makes the server's ``send`` wait
until its socket is writable again, which may be never; if the frame loop awaited that
send, one such peer would freeze control of every UGV. So the loop only ever *offers*
a message, which costs the same whatever the peer does:

* **Slots, newest wins.** A command, a status or a camera frame that could not be sent
  before a newer one exists is worthless: the newer one overwrites it (counted as
  dropped), so a slow peer gets fewer messages, never older ones.
* **A short FIFO** for messages that must not be merged (clock-sync requests, error
  replies), bounded; what does not fit is dropped and counted.
* **Error replies are rate-limited** per peer (a token bucket): a client that sends
  rubbish as fast as it can draws a few replies a second, not one per message.
* **A send deadline.** The peer's sender task sends one message at a time; one that
  cannot be handed to the socket within ``send_timeout_s`` raises
  :class:`PeerTooSlow`, and the endpoint closes and forgets the peer.
"""

from __future__ import annotations

import asyncio
import time
from collections import deque
from typing import Protocol

Payload = str | bytes


class PeerSocket(Protocol):
    async def send_text(self, data: str) -> None: ...
    async def send_bytes(self, data: bytes) -> None: ...


class PeerDropped(Exception):
    """The server gave up on the peer; ``kind`` names why, for the metrics."""

    def __init__(self, reason: str, kind: str) -> None:
        super().__init__(reason)
        self.kind = kind


class PeerTooSlow(PeerDropped):
    """The peer did not take a message within the send deadline."""

    def __init__(self, reason: str) -> None:
        super().__init__(reason, "too_slow")


class TokenBucket:
    """At most ``rate`` events a second on average, ``burst`` at once."""

    def __init__(self, rate: float, burst: float) -> None:
        if not (rate > 0 and burst >= 1):
            raise ValueError("a token bucket needs rate > 0 and burst >= 1")
        self.rate, self.burst = rate, burst
        self._tokens = burst
        self._last: float | None = None

    def take(self, now: float | None = None) -> bool:
        now = time.monotonic() if now is None else now
        if self._last is not None:
            self._tokens = min(self.burst, self._tokens + (now - self._last) * self.rate)
        self._last = now
        if self._tokens < 1.0:
            return False
        self._tokens -= 1.0
        return True


class Outbox:
    """One peer's outbound messages. Offer with :meth:`put_latest` (newest wins per
    slot), :meth:`put` (FIFO) or :meth:`put_error` (FIFO, rate-limited); run
    :meth:`pump` as the peer's sender task. None of the offering methods awaits."""

    def __init__(
        self,
        socket: PeerSocket,
        send_timeout_s: float = 2.0,
        max_queued: int = 16,
        errors_per_s: float = 2.0,
        error_burst: int = 5,
    ) -> None:
        if not send_timeout_s > 0:
            raise ValueError("send_timeout_s must be positive")
        self.socket = socket
        self.send_timeout_s = send_timeout_s
        self._slots: dict[str, Payload] = {}
        self._fifo: deque[Payload] = deque()
        self._max_queued = max_queued
        self._errors = TokenBucket(errors_per_s, error_burst)
        self._wake = asyncio.Event()
        self.closed = False
        self._dropped: PeerDropped | None = None
        self.sent = 0
        self.dropped = 0  # overwritten, or did not fit
        self.errors_suppressed = 0  # error replies not sent because of the rate limit

    def put_latest(self, slot: str, data: Payload) -> None:
        """Offer ``data`` in ``slot``, replacing what is there and not yet sent."""
        if self.closed:
            return
        if slot in self._slots:
            self.dropped += 1
        self._slots[slot] = data
        self._wake.set()

    def put(self, data: Payload) -> bool:
        """Queue ``data`` behind the others; False (dropped) when the queue is full."""
        if self.closed or len(self._fifo) >= self._max_queued:
            self.dropped += 1
            return False
        self._fifo.append(data)
        self._wake.set()
        return True

    def put_error(self, data: Payload) -> bool:
        """Queue an error reply, if the peer's error budget allows one now."""
        if not self._errors.take():
            self.errors_suppressed += 1
            return False
        return self.put(data)

    def close(self) -> None:
        """Offer nothing more; the pump stops once it sees this."""
        self.closed = True
        self._slots.clear()
        self._fifo.clear()
        self._wake.set()

    def drop(self, reason: str, kind: str) -> None:
        """Give up on the peer: the pump raises PeerDropped, and its endpoint closes it."""
        self._dropped = PeerDropped(reason, kind)
        self.close()

    async def flush(self, timeout_s: float) -> None:
        """Wait (at most ``timeout_s``) until what is offered has been handed to the
        socket: before a close, so that the reasons a peer was sent reach it first."""
        deadline = time.monotonic() + timeout_s
        while self.pending and not self.closed and time.monotonic() < deadline:
            await asyncio.sleep(0.005)

    def peek(self, slot: str) -> Payload | None:
        """What waits in ``slot`` (None if nothing)."""
        return self._slots.get(slot)

    @property
    def pending(self) -> int:
        return len(self._slots) + len(self._fifo)

    def _next(self) -> Payload | None:
        # Slots first: a command (or the newest status) matters more than a sync request.
        if self._slots:
            slot = next(iter(self._slots))
            return self._slots.pop(slot)
        if self._fifo:
            return self._fifo.popleft()
        return None

    async def pump(self) -> None:
        """Send until :meth:`close`; raises PeerTooSlow when a send misses its deadline
        (and whatever the socket raises when the peer has gone)."""
        while not self.closed:
            data = self._next()
            if data is None:
                self._wake.clear()
                await self._wake.wait()
                continue
            send = (
                self.socket.send_text(data)
                if isinstance(data, str)
                else self.socket.send_bytes(data)
            )
            try:
                await asyncio.wait_for(send, self.send_timeout_s)
            except TimeoutError:
                raise PeerTooSlow(
                    f"the peer took no message for {self.send_timeout_s:g} s"
                ) from None
            self.sent += 1
        if self._dropped is not None:
            raise self._dropped
