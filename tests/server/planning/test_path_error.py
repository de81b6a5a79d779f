import numpy as np
import pytest

from server.planning.path_error import distance_to_path


def test_distance_to_polyline():
    path = np.array([[0.0, 0.0], [1.0, 0.0], [1.0, 1.0]])
    assert distance_to_path((0.5, 0.2), path) == pytest.approx(0.2)
    assert distance_to_path((1.3, 0.5), path) == pytest.approx(0.3)
    assert distance_to_path((-1.0, 0.0), path) == pytest.approx(1.0)
    assert distance_to_path((3.0, 4.0), np.array([[0.0, 0.0]])) == pytest.approx(5.0)
