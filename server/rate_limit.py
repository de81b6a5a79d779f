"""How often a UGV may be given a goal: a token bucket per UGV.

Each goal costs a plan (on the world worker) and a stored run, so a client that posts
goals in a loop (5000 in 5 s stored 5000 runs) would fill the store and starve the
live world. A UGV's bucket holds ``burst`` goals and refills at ``rate_hz``; a goal
that finds it empty is refused with :class:`GoalRateLimited`, which says when the next
one will be taken. Pure: the clock is passed in.
"""

from __future__ import annotations

from collections.abc import Callable

from server.errors import GoalRateLimited


class GoalRate:
    """A token bucket of goals per UGV id. A bucket that would be full again is
    forgotten, so it keeps state only for the UGVs given goals lately."""

    def __init__(self, rate_hz: float, burst: int, clock: Callable[[], float]) -> None:
        if rate_hz <= 0 or burst < 1:
            raise ValueError(f"a goal rate needs rate_hz > 0 and burst >= 1: {rate_hz}, {burst}")
        self.rate_hz = rate_hz
        self.burst = burst
        self._clock = clock
        self._buckets: dict[str, tuple[float, float]] = {}  # id: (tokens, at)

    def take(self, ugv_id: str) -> None:
        """Take a goal for ``ugv_id``, or raise GoalRateLimited (nothing taken)."""
        now = self._clock()
        self._forget_full(now)
        tokens, at = self._buckets.get(ugv_id, (float(self.burst), now))
        tokens = min(float(self.burst), tokens + (now - at) * self.rate_hz)
        if tokens < 1.0:
            wait_s = (1.0 - tokens) / self.rate_hz
            raise GoalRateLimited(
                f"UGV {ugv_id!r} was given more goals than the server takes: {self.burst} at "
                f"once, then {self.rate_hz:g} a second (ISPACE_SERVER_GOAL_BURST, "
                f"ISPACE_SERVER_GOAL_RATE_HZ); send the goal again in {wait_s:.1f} s",
                retry_after_s=wait_s,
            )
        self._buckets[ugv_id] = (tokens - 1.0, now)

    def tracked(self) -> int:
        """How many UGVs it keeps a bucket for (those given goals lately)."""
        return len(self._buckets)

    def _forget_full(self, now: float) -> None:
        full = [
            ugv_id
            for ugv_id, (tokens, at) in self._buckets.items()
            if tokens + (now - at) * self.rate_hz >= self.burst
        ]
        for ugv_id in full:
            del self._buckets[ugv_id]
