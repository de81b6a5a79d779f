"""What ``ispace demo`` reports of a fleet's runs (experiments/demo_command.py)."""

from __future__ import annotations

import math

import pytest

from experiments.demo_command import closest_approach


def test_the_closest_approach_pairs_samples_near_in_time():
    a = [{"t": t, "true_x": 0.1 * t, "true_y": 0.0} for t in range(10)]
    b = [{"t": t + 0.5, "true_x": 1.0, "true_y": 0.3} for t in range(10)]
    b.append({"t": 99.0, "true_x": None, "true_y": None})
    # Nearest at t = 9.5 against a's t = 9 (0.9, 0) and its neighbours: (0.1, 0.3) away.
    assert closest_approach(a, b) == pytest.approx(math.hypot(0.1, 0.3))
    assert closest_approach(a, []) == math.inf
