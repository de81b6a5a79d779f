import numpy as np
import pytest

from server.run_summary import summarize


def sample(t, x, y, true=None, rtt=0.2):
    tx, ty = true if true is not None else (None, None)
    return {"t": t, "est_x": x, "est_y": y, "true_x": tx, "true_y": ty, "rtt_s": rtt,
            "loop_delay_s": None, "camera_latency_s": None, "gain": 1.0}  # fmt: skip


def test_error_is_scored_on_truth_when_the_simulation_reports_it():
    path = np.array([[0.0, 0.0], [2.0, 0.0]])
    samples = [sample(0.0, 0.0, 0.0, (0.0, 0.01)), sample(1.0, 1.0, 0.0, (1.0, 0.03)),
               sample(2.0, 2.0, 0.0, (2.0, 0.02))]  # fmt: skip
    out = summarize(samples, path)
    assert out["scored_on"] == "truth"
    assert out["err_max_cm"] == pytest.approx(3.0)
    assert out["err_mean_cm"] == pytest.approx(2.0)
    assert out["duration_s"] == 2.0
    assert out["driven_m"] == pytest.approx(2.0, abs=1e-3)
    assert out["rtt_median_s"] == 0.2


def test_estimate_is_used_without_truth_and_an_empty_run_has_no_error():
    path = np.array([[0.0, 0.0], [2.0, 0.0]])
    out = summarize([sample(0.0, 1.0, 0.5)], path)
    assert out["scored_on"] == "estimate" and out["err_max_cm"] == pytest.approx(50.0)
    empty = summarize([], path)
    assert empty["samples"] == 0 and empty["err_max_cm"] is None and empty["scored_on"] is None
