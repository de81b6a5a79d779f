"""The goal rate per UGV (server.rate_limit), on a clock the test moves."""

from __future__ import annotations

import pytest

from server.errors import GoalRateLimited
from server.rate_limit import GoalRate


class Clock:
    def __init__(self) -> None:
        self.now = 100.0

    def __call__(self) -> float:
        return self.now


def test_a_burst_then_a_steady_rate() -> None:
    clock = Clock()
    rate = GoalRate(rate_hz=2.0, burst=3, clock=clock)
    for _ in range(3):
        rate.take("ugv1")
    with pytest.raises(GoalRateLimited, match=r"'ugv1'.*3 at once, then 2 a second") as info:
        rate.take("ugv1")
    assert info.value.retry_after_s == pytest.approx(0.5)
    assert "send the goal again in 0.5 s" in str(info.value)
    clock.now += 0.25
    with pytest.raises(GoalRateLimited) as info:
        rate.take("ugv1")  # a refusal takes nothing: the wait only shrinks
    assert info.value.retry_after_s == pytest.approx(0.25)
    clock.now += 0.25
    rate.take("ugv1")
    with pytest.raises(GoalRateLimited):
        rate.take("ugv1")


def test_each_ugv_has_its_own_bucket() -> None:
    clock = Clock()
    rate = GoalRate(rate_hz=1.0, burst=1, clock=clock)
    rate.take("ugv1")
    rate.take("ugv2")
    with pytest.raises(GoalRateLimited):
        rate.take("ugv1")


def test_5000_goals_in_5_s_give_a_handful_of_runs() -> None:
    clock = Clock()
    rate = GoalRate(rate_hz=1.0, burst=10, clock=clock)  # the server's defaults
    taken = 0
    for k in range(5000):
        clock.now = 100.0 + k * 0.001
        try:
            rate.take("ugv1")
            taken += 1
        except GoalRateLimited:
            pass
    assert taken == 14  # the burst, then one a second


def test_a_bucket_full_again_is_forgotten() -> None:
    clock = Clock()
    rate = GoalRate(rate_hz=1.0, burst=2, clock=clock)
    for k in range(1000):
        rate.take(f"ugv{k}")
    clock.now += 2.0
    rate.take("ugv0")
    assert rate.tracked() == 1  # only the one just given a goal


def test_a_rate_that_takes_nothing_is_refused() -> None:
    with pytest.raises(ValueError, match="burst >= 1"):
        GoalRate(rate_hz=1.0, burst=0, clock=Clock())
