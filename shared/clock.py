"""NTP-style estimate of a peer's clock offset over a network link (pure, no sockets).

The on-wire exchange of RFC 5905 (section 8): we send at ``t1`` (our clock), the peer
receives at ``t2`` and answers at ``t3`` (its clock), we receive at ``t4`` (ours). Then

    offset = ((t2 - t1) + (t3 - t4)) / 2      (peer clock minus ours)
    delay  = (t4 - t1) - (t3 - t2)            (the round trip, less the peer's hold time)

Each sample's offset is wrong by half the asymmetry of its two directions (at most
``delay / 2``). NTP's clock filter trusts the one sample with the smallest delay, which
is right for queueing delay (the quiet exchange has no asymmetry) but no help for
symmetric jitter, where a sample's asymmetry is independent of its total delay: with
normal jitter of sigma per direction the minimum-delay sample is still off by
sigma / sqrt(2). So we keep both ideas: of a sliding window, the half with the smallest
delays is trusted, and its median offset is the estimate. Over seeded netem links
(``tests/shared/test_clock.py``) this halves the error for normal and pareto-normal
jitter, and stays close to NTP's choice for uniform and pareto jitter, where the
quietest exchange is nearly symmetric anyway.

A link whose two directions differ in delay on average biases the offset by half the
difference: no two-way exchange can tell that apart from a clock offset.
"""

from __future__ import annotations

import statistics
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
    """The offset of a peer's clock: the median offset of the lower-delay half of the
    last ``window`` exchanges."""

    def __init__(self, window: int = 16) -> None:
        if window < 1:
            raise ValueError("window must be >= 1")
        self._samples: deque[SyncSample] = deque(maxlen=window)
        self.offset_s: float | None = None
        # The median round trip of the trusted exchanges: the true offset lies within
        # about half of it of the estimate, whatever the link's asymmetry.
        self.delay_s: float | None = None

    def add(self, t1: float, t2: float, t3: float, t4: float) -> float | None:
        """Take one exchange; returns the offset now estimated (None if there is none).

        A nonsense exchange (answered before it was asked, or sent by the peer before
        it arrived) is dropped and leaves the estimate as it was.
        """
        sample = sync_sample(t1, t2, t3, t4)
        if not sample.delay_s >= 0.0 or t4 < t1 or t3 < t2:
            return self.offset_s
        self._samples.append(sample)
        by_delay = sorted(self._samples, key=lambda s: s.delay_s)
        trusted = by_delay[: max(1, len(by_delay) // 2)]
        self.offset_s = statistics.median(s.offset_s for s in trusted)
        self.delay_s = statistics.median(s.delay_s for s in trusted)
        return self.offset_s

    def to_local(self, t_peer: float) -> float:
        """A peer timestamp on our clock (unchanged until the first exchange)."""
        return t_peer if self.offset_s is None else t_peer - self.offset_s
