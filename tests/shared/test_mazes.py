import cv2
import numpy as np
import pytest

from shared.mazes import perfect_maze


@pytest.mark.parametrize("algorithm", ["prim", "backtracker"])
def test_perfect_maze_is_a_spanning_tree(algorithm):
    free = perfect_maze(12, 17, seed=3, algorithm=algorithm)
    assert free.shape == (25, 35)
    count, _ = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
    assert count == 2  # background + one free component
    # A tree: edges (4-adjacent free pairs) = nodes - 1.
    edges = int((free[:, 1:] & free[:, :-1]).sum() + (free[1:, :] & free[:-1, :]).sum())
    assert edges == int(free.sum()) - 1


def test_seeded():
    assert np.array_equal(perfect_maze(8, 8, seed=5), perfect_maze(8, 8, seed=5))
    assert not np.array_equal(perfect_maze(8, 8, seed=5), perfect_maze(8, 8, seed=6))
