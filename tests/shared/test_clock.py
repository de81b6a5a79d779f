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


def loaded_exchanges(rng: random.Random, n: int, quiet: set[int], offset: float = 0.7):
    """``n`` exchanges a second apart over loopback (0.5 ms each way) whose replies,
    but for those in ``quiet``, wait 20-900 ms for a loaded machine to read them (the
    receiver's event loop is busy, or the reply is stuck behind frames): each such wait
    puts the exchange's offset half of it off."""
    out = []
    for i in range(n):
        back = 0.0005 if i in quiet else 0.0005 + rng.uniform(0.02, 0.9)
        out.append(exchange(float(i), offset, 0.0005, back))
    return out


def test_under_load_the_few_quiet_exchanges_set_the_offset():
    # 3 of 16 exchanges quiet: the rest were slowed on their way back by the load.
    # The old estimate, the median of the lower-delay half, took in five slowed
    # exchanges and was 16-88 ms off; the quiet ones alone are within 1 ms.
    for seed in range(20):
        rng = random.Random(seed)
        sync = ClockSync(window=16)
        for ts in loaded_exchanges(rng, 16, quiet=set(rng.sample(range(16), 3))):
            sync.add(*ts)
        assert sync.offset_s == pytest.approx(0.7, abs=0.001)
        assert sync.uncertainty_s is not None and sync.uncertainty_s < 0.002


def test_one_slow_exchange_does_not_move_the_estimate():
    rng = random.Random(3)
    sync = ClockSync(window=16)
    for i in range(7):  # quiet, with a little jitter each way
        out, back = (0.001 + rng.uniform(0, 2e-4) for _ in "ab")
        sync.add(*exchange(float(i), 0.7, out, back))
    before = sync.offset_s, sync.delay_s, sync.uncertainty_s
    # Its reply waited 0.6 s for the loop. (The old estimate took the lower half of
    # the window by count, so this one let a further quiet exchange in: it moved.)
    sync.add(*exchange(7.0, 0.7, 0.001, 0.6))
    assert (sync.offset_s, sync.delay_s, sync.uncertainty_s) == before


def test_the_first_slow_exchange_is_the_estimate_until_a_quieter_one_comes():
    sync = ClockSync()
    sync.add(*exchange(0.0, 0.7, 0.001, 0.8))  # the only one so far: slowed by the load
    assert sync.offset_s == pytest.approx(0.7 - 0.4, abs=0.001)
    # Its uncertainty says so: the truth is within half its round trip.
    assert sync.uncertainty_s == pytest.approx(0.4, abs=0.001)
    sync.add(*exchange(1.0, 0.7, 0.001, 0.001))
    assert sync.offset_s == pytest.approx(0.7, abs=1e-9)
    assert sync.uncertainty_s == pytest.approx(0.001, abs=1e-6)


def test_the_truth_is_always_within_the_uncertainty():
    # Whatever the delays of each direction (never negative), of queueing, jitter or
    # load, the offset estimate is within its uncertainty of the truth.
    rng = random.Random(11)
    for _ in range(300):
        sync = ClockSync(window=rng.choice([1, 4, 16]))
        for i in range(rng.randint(1, 40)):
            out = rng.choice([0.0, 0.001, 0.05, 0.3]) + rng.expovariate(1 / 0.05)
            back = rng.choice([0.0, 0.001, 0.05, 0.3]) + rng.expovariate(1 / 0.05)
            sync.add(*exchange(float(i), -4.2, out, back))
            assert sync.offset_s is not None and sync.uncertainty_s is not None
            assert abs(sync.offset_s + 4.2) <= sync.uncertainty_s + 1e-9


def test_after_a_slowed_burst_the_first_quiet_exchange_sets_the_offset():
    # The connection's burst of four exchanges, all of whose replies were read about
    # 1.1 s late (by an event loop busy for that long): a camera on our own clock looks
    # 0.55 s behind, and its frames 0.55 s ahead, over the 0.5 s allowed. The
    # uncertainty says how far off that may be.
    sync = ClockSync()
    for i in range(4):
        sync.add(*exchange(0.1 * i, 0.0, 0.0005, 1.1 - 0.01 * i))
    assert sync.offset_s == pytest.approx(-0.54, abs=0.01)
    assert sync.uncertainty_s is not None and sync.uncertainty_s >= abs(sync.offset_s)
    # The next exchange, a second later, is quiet. The old estimate (the lower half by
    # count) averaged it with a slowed one and was still 0.27 s off: frames stayed
    # refused for another second, past the 20 in a row (1.3 s at 15 fps) that drop the
    # camera.
    sync.add(*exchange(1.5, 0.0, 0.0005, 0.0005))
    assert sync.offset_s == pytest.approx(0.0, abs=1e-9)
