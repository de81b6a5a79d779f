import random
import statistics

import pytest

from shared.clock import ClockSync, sync_sample
from shared.delay import DelayModel, DelaySpec, Distribution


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


def test_quiet_exchanges_win_over_queueing():
    rng = random.Random(1)
    sync = ClockSync(window=16)
    for i in range(16):
        # Queueing adds delay to a direction now and then; the quiet exchanges are true.
        out, back = (0.05 + (rng.uniform(0, 0.2) if rng.random() < 0.4 else 0.0) for _ in "ab")
        sync.add(*exchange(10.0 * i, 2.5, out, back))
    assert sync.offset_s == pytest.approx(2.5, abs=0.01)
    assert sync.to_local(102.5) == pytest.approx(100.0, abs=0.01)


def errors_over_seeds(distribution: Distribution, window: int = 16) -> tuple[list, list]:
    """|offset error| of ClockSync and of NTP's bare minimum-delay sample, per seed, over
    a netem link (``jitter`` 30 ms each way) with a true offset of 0."""
    ours, min_delay = [], []
    for seed in range(200):
        spec = DelaySpec(delay_s=0.3, jitter_s=0.03, distribution=distribution)
        out, back = DelayModel(spec, seed), DelayModel(spec, seed + 1000)
        sync = ClockSync(window)
        samples = []
        for i in range(window):
            t1 = float(i)
            t2 = t1 + out.sample()
            ts = (t1, t2, t2, t2 + back.sample())
            sync.add(*ts)
            samples.append(sync_sample(*ts))
        ours.append(abs(sync.offset_s))
        min_delay.append(abs(min(samples, key=lambda s: s.delay_s).offset_s))
    return ours, min_delay


@pytest.mark.parametrize("distribution", ["normal", "paretonormal"])
def test_symmetric_jitter_is_averaged_out(distribution):
    # The minimum-delay sample's asymmetry is as wide as any sample's under normal
    # jitter (sigma / sqrt 2, 21 ms here); the median of the quiet half is 2x closer.
    ours, min_delay = errors_over_seeds(distribution)
    assert statistics.mean(ours) < 0.6 * statistics.mean(min_delay)
    assert max(ours) < 0.6 * max(min_delay)


@pytest.mark.parametrize("distribution", ["uniform", "pareto"])
def test_bounded_or_one_sided_jitter_is_about_as_good_as_the_minimum_delay_sample(
    distribution,
):
    # Here the quietest exchange is nearly symmetric, so NTP's choice is hard to beat;
    # the median of the quiet half stays close to it, and its worst case is no worse.
    ours, min_delay = errors_over_seeds(distribution)
    assert statistics.mean(ours) < 1.25 * statistics.mean(min_delay)
    assert max(ours) <= max(min_delay)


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
