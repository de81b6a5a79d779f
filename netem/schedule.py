"""When each chunk may leave, and a tally of what left; pure, no asyncio or sockets.

The release time uses the very ``DelayModel`` the virtual-time harness uses, so the real
and simulated links have the same delay statistics for the same settings:

    release = max(arrival + serialization + loss stall + sampled delay, previous release)

The ``max`` keeps the byte order (TCP never reorders bytes), so jitter shows up as
head-of-line blocking, exactly as ``OrderedLink`` models it. Loss is modelled as a
retransmission stall on the chunk, never as dropped bytes, because TCP never drops bytes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import BaseModel, ConfigDict

from netem.units import DirectionConfig
from shared.delay import DelayModel, OrderedLink


@dataclass(frozen=True)
class Stamp:
    """When a chunk that arrived at ``arrival`` may leave, and why."""

    arrival: float
    release: float
    lost: bool

    @property
    def delay_s(self) -> float:
        return self.release - self.arrival


def seeds_for(seed: int, connection: int, direction: int) -> tuple[int, int]:
    """Independent (delay, loss) seeds per connection and direction, reproducible from
    the proxy's one seed, so two connections never share a random stream."""
    state = np.random.SeedSequence(entropy=seed, spawn_key=(connection, direction))
    words = state.generate_state(2)
    return int(words[0]), int(words[1])


class ChunkScheduler:
    """Release times for the chunks of one direction of one connection.

    The delay comes from ``DelayModel`` through ``OrderedLink``, so a chunk never leaves
    before the one ahead of it. Settings are passed per chunk: a mid-run change applies
    to new chunks, while the random stream and the correlation state carry on.
    """

    def __init__(self, config: DirectionConfig, delay_seed: int = 0, loss_seed: int = 1) -> None:
        self._link = OrderedLink(DelayModel(config.delay, seed=delay_seed))
        self._loss_rng = np.random.default_rng(loss_seed)
        self._wire_free_at = -math.inf

    def schedule(self, arrival: float, size: int, config: DirectionConfig) -> Stamp:
        self._link.model.spec = config.delay
        start = self._serialized(arrival, size, config.rate_bps)
        lost = config.loss > 0.0 and float(self._loss_rng.random()) < config.loss
        if lost:
            start += config.loss_stall_s
        return Stamp(arrival=arrival, release=self._link.arrival(start), lost=lost)

    def _serialized(self, arrival: float, size: int, rate_bps: float | None) -> float:
        """When the last byte is on the wire: chunks queue behind each other at the
        rate, as netem's ``rate`` does."""
        if rate_bps is None:
            self._wire_free_at = arrival
            return arrival
        self._wire_free_at = max(arrival, self._wire_free_at) + size / rate_bps
        return self._wire_free_at


# --------------------------------------------------------------------------- counters


class DirectionCounters(BaseModel):
    """What one direction has done so far, over all connections."""

    model_config = ConfigDict(frozen=True)

    bytes_received: int
    bytes_delivered: int
    chunks: int
    lost_chunks: int
    current_delay_s: float
    mean_delay_s: float


class ProxyCounters(BaseModel):
    """The ``counters`` member of ``GET /``: connections and both directions."""

    model_config = ConfigDict(frozen=True)

    connections_active: int
    connections_total: int
    client_to_upstream: DirectionCounters
    upstream_to_client: DirectionCounters


@dataclass
class Tally:
    """The mutable counters behind ``DirectionCounters``, one per direction, shared by
    that direction's pumps on every connection."""

    bytes_received: int = 0
    bytes_delivered: int = 0
    chunks: int = 0
    lost_chunks: int = 0
    current_delay_s: float = 0.0
    total_delay_s: float = 0.0

    def stamped(self, size: int, stamp: Stamp) -> None:
        self.bytes_received += size
        self.chunks += 1
        self.lost_chunks += int(stamp.lost)
        self.current_delay_s = stamp.delay_s
        self.total_delay_s += stamp.delay_s

    def snapshot(self) -> DirectionCounters:
        mean = self.total_delay_s / self.chunks if self.chunks else 0.0
        return DirectionCounters(
            bytes_received=self.bytes_received,
            bytes_delivered=self.bytes_delivered,
            chunks=self.chunks,
            lost_chunks=self.lost_chunks,
            current_delay_s=self.current_delay_s,
            mean_delay_s=mean,
        )
