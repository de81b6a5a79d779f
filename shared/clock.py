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

On a loaded machine an exchange is slowed by scheduling, not by the network: a reply
waits for a busy event loop to read it, or behind frames in a socket's buffer, and its
offset is half that wait off. Such waits are long against the link's own jitter and
may hit most of a window (a burst at connection, while a server imports and compiles,
can be slowed throughout), so trusting the lower half *by count* took slowed exchanges
in (16-88 ms off, at 3 quiet exchanges in 16; the patrol demo on a loaded machine
refused its camera's frames as "captured 0.54 s in the server's future"). So before the
half is taken, the window is cut to the *quiet* exchanges, those whose round trip is
within ``QUIET_RATIO`` of the smallest (plus ``QUIET_SLACK_S``), as NTP's clock filter
keeps to its minimum-delay sample: under jitter alone every exchange is quiet and the
median of the lower half is as before; under load only the unhindered ones count, and
a slow exchange, however slow, moves nothing.

Each exchange's offset is within half its round trip of the truth (whatever each
direction's share of it), so the estimate is within half the largest round trip it
trusted: that is ``uncertainty_s``, a bound a caller can rely on (what may be taken
as "in the future", or how old a command may be).

A link whose two directions differ in delay on average biases the offset by half the
difference: no two-way exchange can tell that apart from a clock offset. The bound
above still holds.
"""

from __future__ import annotations

import statistics
from collections import deque
from dataclasses import dataclass

# An exchange is quiet when its round trip is within this of the window's smallest:
# wide enough for a netem link's jitter alone to leave every exchange quiet (30 ms a
# direction on a 0.6 s round trip: the seeded tests' mean error is 7.5 ms, as it was
# without the cut), far narrower than a scheduling wait on loopback (a 1 ms round trip
# against 20 ms and more).
QUIET_RATIO = 0.5
QUIET_SLACK_S = 0.002  # ... plus this, for loopback's own sub-millisecond jitter


@dataclass(frozen=True, slots=True)
class SyncSample:
    offset_s: float
    delay_s: float


def sync_sample(t1: float, t2: float, t3: float, t4: float) -> SyncSample:
    """One exchange's offset (peer minus ours) and round-trip delay (RFC 5905 §8)."""
    return SyncSample(offset_s=((t2 - t1) + (t3 - t4)) / 2.0, delay_s=(t4 - t1) - (t3 - t2))


class ClockSync:
    """The offset of a peer's clock: the median offset of the lower-delay half of the
    quiet exchanges among the last ``window`` (see the module docstring)."""

    def __init__(self, window: int = 16) -> None:
        if window < 1:
            raise ValueError("window must be >= 1")
        self._samples: deque[SyncSample] = deque(maxlen=window)
        self.offset_s: float | None = None
        # The median round trip of the trusted exchanges.
        self.delay_s: float | None = None
        # Half the largest round trip trusted: the true offset is within this of the
        # estimate, whatever the link's asymmetry.
        self.uncertainty_s: float | None = None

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
        quiet_below = by_delay[0].delay_s * (1.0 + QUIET_RATIO) + QUIET_SLACK_S
        quiet = [s for s in by_delay if s.delay_s <= quiet_below]
        trusted = quiet[: max(1, len(quiet) // 2)]
        self.offset_s = statistics.median(s.offset_s for s in trusted)
        self.delay_s = statistics.median(s.delay_s for s in trusted)
        self.uncertainty_s = trusted[-1].delay_s / 2.0
        return self.offset_s

    def to_local(self, t_peer: float) -> float:
        """A peer timestamp on our clock (unchanged until the first exchange)."""
        return t_peer if self.offset_s is None else t_peer - self.offset_s
