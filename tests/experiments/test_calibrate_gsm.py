"""How ``ispace calibrate-gsm`` turns its runs into the predicted loop's table."""

from __future__ import annotations

import itertools
from typing import Any

from experiments.calibrate_gsm import (
    DRIVES,
    ERRORS_CM,
    PREDICT_DELAYS,
    PREDICT_GAINS,
    predict_table,
)


def fake_rows(error_of, max_error_of) -> list[dict[str, Any]]:
    """One run per delay, drive and gain, with the given prediction and max errors."""
    return [
        {
            "gsm": "fixed+predict",
            "delay_s": d,
            "fixed_gain": g,
            "drive": name,
            "arrived": True,
            "collided": False,
            "err_mean_cm": 1.0,
            "err_max_cm": max_error_of(d, name, g),
            "time_s": 30.0 / g,
            "pred_err_mean_cm": error_of(d, name),
        }
        for d, name, g in itertools.product(PREDICT_DELAYS, DRIVES, PREDICT_GAINS)
    ]


def test_a_well_predicted_loop_keeps_the_top_gain_and_a_badly_predicted_one_loses_it():
    # The slipping drive is predicted 4 cm off and strays beyond 6 cm above gain 1.5;
    # every other drive is predicted within 1 cm and stays accurate at any gain.
    slipping = "slipping, 10 % slow"

    def error_of(d: float, name: str) -> float:
        return 4.0 if name == slipping else 0.3 + 0.2 * d

    def max_error_of(d: float, name: str, g: float) -> float:
        return 9.0 if name == slipping and g > 1.5 else 4.5

    table = predict_table(fake_rows(error_of, max_error_of), seeds=1)
    assert table.errors_cm == ERRORS_CM and table.delays_s == PREDICT_DELAYS
    top = max(PREDICT_GAINS)
    for d in PREDICT_DELAYS:
        assert table.gain(d, 0.5) == top  # trusted: as fast as the table goes
        assert table.gain(d, 5.0) == 1.5  # as badly predicted as the slipping UGV
    for row in table.gains:
        assert list(row) == sorted(row, reverse=True)


def test_no_gain_rises_with_the_delay_and_failures_fall_back_to_the_lowest_cost():
    def error_of(d: float, name: str) -> float:
        return 0.4

    def max_error_of(d: float, name: str, g: float) -> float:
        # Beyond 1.5 s every gain strays (no gain is good): the cheapest one is taken.
        return 9.0 if d > 1.5 else (7.0 if d >= 1.2 and g > 2.0 else 4.0)

    table = predict_table(fake_rows(error_of, max_error_of), seeds=1)
    column = [row[0] for row in table.gains]
    assert column == sorted(column, reverse=True)
    assert table.gain(0.6, 0.5) == 3.0 and table.gain(1.2, 0.5) == 2.0
    # Past 1.5 s nothing was good: the lowest cost (fastest here) capped by 1.2 s's gain.
    assert table.gain(2.5, 0.5) == 2.0
