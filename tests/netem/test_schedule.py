"""The pure scheduler: release times from the harness's delay model, rate and loss."""

from __future__ import annotations

import itertools

import numpy as np
import pytest

from netem.schedule import ChunkScheduler, Stamp, Tally, seeds_for
from netem.units import DirectionConfig
from shared.delay import DelayModel, DelaySpec, OrderedLink


def test_scheduler_draws_from_delay_model_and_keeps_order() -> None:
    spec = DelaySpec(delay_s=0.05, jitter_s=0.04, correlation=0.25, distribution="normal")
    config = DirectionConfig(delay=spec)
    arrivals = [i * 0.001 for i in range(500)]
    scheduler = ChunkScheduler(config, delay_seed=11, loss_seed=12)
    releases = [scheduler.schedule(t, 100, config).release for t in arrivals]
    link = OrderedLink(DelayModel(spec, seed=11))
    assert releases == [link.arrival(t) for t in arrivals]
    assert all(b >= a for a, b in itertools.pairwise(releases))
    assert all(r >= t for r, t in zip(releases, arrivals, strict=True))
    raw_model = DelayModel(spec, seed=11)
    raw = [t + raw_model.sample() for t in arrivals]
    assert any(b < a for a, b in itertools.pairwise(raw)), "jitter should reorder raw"


def test_scheduler_rate_and_loss() -> None:
    capped = DirectionConfig(rate_bps=10_000.0)
    scheduler = ChunkScheduler(capped)
    releases = [scheduler.schedule(0.0, 1000, capped).release for _ in range(10)]
    assert releases == pytest.approx([0.1 * (i + 1) for i in range(10)])

    lost = DirectionConfig(delay=DelaySpec(delay_s=0.05), loss=1.0, loss_stall_s=0.25)
    stamp = ChunkScheduler(lost).schedule(1.0, 10, lost)
    assert stamp.lost and stamp.release == pytest.approx(1.3)

    some = DirectionConfig(loss=0.3)
    scheduler = ChunkScheduler(some, loss_seed=5)
    fraction = np.mean([scheduler.schedule(i, 10, some).lost for i in range(2000)])
    assert 0.25 < fraction < 0.35


def test_seeds_differ_per_connection_and_direction_and_repeat_per_seed() -> None:
    seeds = {seeds_for(0, c, d) for c in range(5) for d in (0, 1)}
    assert len(seeds) == 10
    assert seeds_for(3, 1, 0) == seeds_for(3, 1, 0) != seeds_for(4, 1, 0)


def test_tally_counts_stamps() -> None:
    tally = Tally()
    assert tally.snapshot().mean_delay_s == 0.0
    tally.stamped(100, Stamp(arrival=1.0, release=1.25, lost=False))
    tally.stamped(50, Stamp(arrival=2.0, release=2.75, lost=True))
    tally.bytes_delivered += 100
    shown = tally.snapshot()
    assert (shown.bytes_received, shown.bytes_delivered, shown.chunks) == (150, 100, 2)
    assert shown.lost_chunks == 1
    assert shown.current_delay_s == pytest.approx(0.75)
    assert shown.mean_delay_s == pytest.approx(0.5)
