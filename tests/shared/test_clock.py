import random

import pytest

from shared.clock import ClockSync, sync_sample


def exchange(t1: float, offset: float, out_s: float, back_s: float, hold_s: float = 0.001):
    """Timestamps of one exchange with a peer whose clock is ``offset`` ahead of ours."""
    t2 = t1 + out_s + offset
    t3 = t2 + hold_s
    t4 = t1 + out_s + hold_s + back_s
    return t1, t2, t3, t4


def test_symmetric_link_gives_the_exact_offset_and_round_trip():
    s = sync_sample(*exchange(100.0, offset=5.0, out_s=0.2, back_s=0.2))
    assert s.offset_s == pytest.approx(5.0)
    assert s.delay_s == pytest.approx(0.4)


def test_asymmetry_biases_the_offset_by_half_the_difference():
    s = sync_sample(*exchange(100.0, offset=-3.0, out_s=0.3, back_s=0.1))
    assert s.offset_s == pytest.approx(-3.0 + 0.1)


def test_the_minimum_delay_sample_wins_under_jitter():
    rng = random.Random(1)
    sync = ClockSync(window=8)
    for i in range(8):
        # Queueing adds delay to one direction at random: the quiet exchange is the truth.
        out, back = 0.05 + rng.uniform(0, 0.2), 0.05 + rng.uniform(0, 0.2)
        if i == 5:
            out = back = 0.05
        sync.add(*exchange(10.0 * i, 2.5, out, back))
    assert sync.offset_s == pytest.approx(2.5, abs=1e-9)
    assert sync.to_local(102.5) == pytest.approx(100.0)


def test_old_samples_leave_the_window():
    sync = ClockSync(window=2)
    sync.add(*exchange(0.0, 1.0, 0.01, 0.01))  # a quiet sample of an old offset
    sync.add(*exchange(1.0, 4.0, 0.1, 0.1))
    sync.add(*exchange(2.0, 4.0, 0.1, 0.1))
    assert sync.offset_s == pytest.approx(4.0)


def test_nonsense_exchanges_are_ignored():
    sync = ClockSync()
    assert sync.to_local(7.0) == 7.0  # no estimate yet: same clock assumed
    assert sync.add(5.0, 5.0, 5.0, 4.0) is None  # answered before it was asked
    assert sync.add(0.0, 10.0, 9.0, 0.1) is None  # the peer sent before it received
    sync.add(*exchange(0.0, 1.0, 0.01, 0.01))
    assert sync.offset_s == pytest.approx(1.0)
    with pytest.raises(ValueError):
        ClockSync(window=0)
