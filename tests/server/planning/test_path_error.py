import numpy as np
import pytest

from server.planning.path_error import distance_to_path, distances_to_path


def test_distance_to_polyline():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    assert distance_to_path((0.5, 0.2), path) == pytest.approx(0.2)
    assert distance_to_path((1.3, 0.5), path) == pytest.approx(0.3)
    assert distance_to_path((-1.0, 0.0), path) == pytest.approx(1.0)
    assert distance_to_path((3.0, 4.0), np.array([[0.0, 0.0]])) == pytest.approx(5.0)


def test_batched_distances_match_one_at_a_time():
    rng = np.random.default_rng(3)
    path = np.cumsum(rng.normal(0.0, 0.05, (300, 2)), axis=0)
    points = rng.uniform(-1.0, 1.0, (600, 2))  # more than one batch
    batched = distances_to_path(points, path)
    assert batched.shape == (600,)
    for p, d in zip(points[::37], batched[::37], strict=True):
        a, b = path[:-1], path[1:]
        t = np.clip(((p - a) * (b - a)).sum(1) / ((b - a) ** 2).sum(1), 0, 1)
        assert d == pytest.approx(np.hypot(*(a + (b - a) * t[:, None] - p).T).min())


def test_an_empty_path_is_an_error():
    with pytest.raises(ValueError):
        distances_to_path([(0.0, 0.0)], np.zeros((0, 2)))


def test_uneven_segments_still_give_the_exact_distance():
    # One long segment among short ones: the nearest point can lie mid-segment, far
    # from any vertex, and must still be found.
    rng = np.random.default_rng(4)
    short = np.cumsum(rng.normal(0.0, 0.01, (400, 2)), axis=0)
    path = np.vstack([short, short[-1] + [2.0, 0.0]])
    points = np.vstack([short[-1] + [1.0, 0.05], rng.uniform(-0.5, 2.5, (300, 2))])
    batched = distances_to_path(points, path)
    assert batched[0] == pytest.approx(0.05)
    one_by_one = [distance_to_path(tuple(p), path) for p in points[:40]]  # the dense pass
    assert batched[:40] == pytest.approx(one_by_one)
