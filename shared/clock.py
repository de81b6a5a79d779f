"""NTP-style estimate of a peer's clock offset over a network link (pure, no sockets).

The on-wire exchange of RFC 5905 (section 8): we send at ``t1`` (our clock), the peer
receives at ``t2`` and answers at ``t3`` (its clock), we receive at ``t4`` (ours). Then

    offset = ((t2 - t1) + (t3 - t4)) / 2      (peer clock minus ours)
    delay  = (t4 - t1) - (t3 - t2)            (the round trip, less the peer's hold time)

Each sample's offset is wrong by at most ``delay / 2`` (by half the asymmetry of the two
directions), so, like NTP's clock filter, we trust the sample with the smallest delay in
a sliding window. A link whose two directions differ in delay biases the offset by half
the difference: no two-way exchange can tell that apart from a clock offset.
"""

from __future__ import annotations

from collections import deque
from dataclasses import dataclass


@dataclass(frozen=True, slots=True)
class SyncSample:
    offset_s: float
    delay_s: float


def sync_sample(t1: float, t2: float, t3: float, t4: float) -> SyncSample:
    """One exchange's offset (peer minus ours) and round-trip delay (RFC 5905 §8)."""
    return SyncSample(offset_s=((t2 - t1) + (t3 - t4)) / 2.0, delay_s=(t4 - t1) - (t3 - t2))


class ClockSync:
    """The offset of a peer's clock, from the minimum-delay sample of the last ``window``."""

    def __init__(self, window: int = 8) -> None:
        if window < 1:
            raise ValueError("window must be >= 1")
        self._samples: deque[SyncSample] = deque(maxlen=window)
        self.best: SyncSample | None = None

    def add(self, t1: float, t2: float, t3: float, t4: float) -> SyncSample | None:
        """Take one exchange; returns the sample now trusted (None if it was refused)."""
        sample = sync_sample(t1, t2, t3, t4)
        if not sample.delay_s >= 0.0 or t4 < t1 or t3 < t2:
            return self.best  # a reply to a request we never sent, or clocks gone wrong
        self._samples.append(sample)
        self.best = min(self._samples, key=lambda s: s.delay_s)
        return self.best

    @property
    def offset_s(self) -> float | None:
        return None if self.best is None else self.best.offset_s

    def to_local(self, t_peer: float) -> float:
        """A peer timestamp on our clock (unchanged until the first exchange)."""
        return t_peer if self.best is None else t_peer - self.best.offset_s
