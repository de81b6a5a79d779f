import itertools

import numpy as np
import pytest

from shared.delay import DelayModel, DelaySpec, OrderedLink, standard_variate


def draws(spec, n=20000, seed=3):
    model = DelayModel(spec, seed)
    return np.array([model.sample() for _ in range(n)])


def test_constant_delay():
    assert set(draws(DelaySpec(delay_s=0.15), 100)) == {0.15}


@pytest.mark.parametrize("dist", ["uniform", "normal", "pareto", "paretonormal"])
def test_distributions_centre_on_the_delay(dist):
    x = draws(DelaySpec(delay_s=0.2, jitter_s=0.02, distribution=dist))
    assert x.mean() == pytest.approx(0.2, abs=0.003)
    assert x.min() >= 0.0


def test_spreads():
    uniform = draws(DelaySpec(delay_s=0.2, jitter_s=0.03, distribution="uniform"))
    assert uniform.min() >= 0.17 - 1e-12 and uniform.max() <= 0.23 + 1e-12
    normal = draws(DelaySpec(delay_s=0.2, jitter_s=0.03, distribution="normal"))
    assert normal.std() == pytest.approx(0.03, rel=0.05)
    pareto = draws(DelaySpec(delay_s=0.2, jitter_s=0.03, distribution="pareto"))
    assert pareto.max() - 0.2 > 3 * (0.2 - pareto.min())  # a long right tail


def test_correlation_makes_neighbours_alike():
    def lag1(x):
        return np.corrcoef(x[:-1], x[1:])[0, 1]

    free = draws(DelaySpec(delay_s=0.2, jitter_s=0.05, correlation=0.0))
    tied = draws(DelaySpec(delay_s=0.2, jitter_s=0.05, correlation=0.75))
    assert abs(lag1(free)) < 0.05 and lag1(tied) > 0.5


def test_seeded():
    spec = DelaySpec(delay_s=0.1, jitter_s=0.05, distribution="normal")
    assert np.array_equal(draws(spec, 50, 1), draws(spec, 50, 1))
    assert not np.array_equal(draws(spec, 50, 1), draws(spec, 50, 2))


def test_ordered_link_never_reorders():
    link = OrderedLink(DelayModel(DelaySpec(delay_s=0.1, jitter_s=0.1, distribution="normal"), 0))
    arrivals = [link.arrival(t / 100) for t in range(500)]
    assert all(b >= a for a, b in itertools.pairwise(arrivals))


def test_variate_shapes():
    assert standard_variate("uniform", 0.0, 0.5) == -1.0
    assert standard_variate("normal", 0.5, 0.5) == 0.0
