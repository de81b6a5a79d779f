import math

import pytest

from server.control.gsm import (
    DelayEstimator,
    FeedbackPreprocessor,
    GainSchedule,
    GainScheduler,
    GsmOptions,
)
from server.control.quadratic import QuadraticParams, Twist


def test_estimator_follows_rfc6298():
    est = DelayEstimator()
    assert est.bound is None
    est.update(0.4)
    assert est.srtt == 0.4 and est.rttvar == 0.2 and est.bound == pytest.approx(1.2)
    est.update(0.8)
    assert est.rttvar == pytest.approx(0.75 * 0.2 + 0.25 * 0.4)
    assert est.srtt == pytest.approx(0.875 * 0.4 + 0.125 * 0.8)
    for _ in range(200):
        est.update(0.6)
    assert est.srtt == pytest.approx(0.6, abs=1e-3) and est.rttvar < 1e-3
    est.update(float("nan"))
    est.update(-1.0)
    assert est.samples == 202


def test_schedule_interpolates_and_validates():
    s = GainSchedule((0.0, 1.0, 2.0), (2.0, 1.0, 0.5))
    assert s.gain(0.5) == pytest.approx(1.5)
    assert s.gain(-1.0) == 2.0 and s.gain(9.0) == 0.5
    assert GainSchedule.from_json(s.to_json()) == s
    with pytest.raises(ValueError):
        GainSchedule((0.0, 0.0), (1.0, 1.0))
    with pytest.raises(ValueError):
        GainSchedule((0.0,), (0.0,))
    packaged = GainSchedule.packaged()
    assert len(packaged.delays_s) >= 2 and "command" in packaged.meta


def test_preprocessor_drops_stale_and_out_of_order_frames():
    pre = FeedbackPreprocessor()
    assert pre.accept(1, 0.0) and pre.accept(3, 0.2)
    assert not pre.accept(2, 0.1)  # older sequence
    assert not pre.accept(3, 0.2)  # repeated
    assert not pre.accept(4, 0.15)  # captured before the newest frame
    assert pre.dropped == 3


def test_prediction_replays_commands_in_flight():
    pre = FeedbackPreprocessor()
    # Sent at t = 1.0: 0.2 m/s straight; each command acts 0.3 s after it is sent.
    pre.record(1.0, Twist(0.2, 0.0))
    # Seen at t = 1.0 at the origin; now is 1.5, so the next command acts at 1.8.
    x, y, th = pre.predict((0.0, 0.0, 0.0), t_capture=1.0, now=1.5, command_delay_s=0.3)
    assert x == pytest.approx(0.2 * (1.8 - 1.3)) and y == 0.0 and th == 0.0
    pre.record(1.5, Twist(0.0, 1.0))  # then a turn on the spot, acting from 1.8
    x2, _, th2 = pre.predict((0.0, 0.0, 0.0), t_capture=1.0, now=2.0, command_delay_s=0.3)
    assert x2 == pytest.approx(0.1) and th2 == pytest.approx(0.5)
    assert pre.predict((1.0, 2.0, 0.3), 5.0, 5.0, 0.0) == (1.0, 2.0, 0.3)


def test_gain_scheduler_scales_and_saturates():
    table = GainSchedule((0.0, 1.0), (2.0, 0.5))
    gsm = GainScheduler(
        table, GsmOptions(schedule=True, predict=False), QuadraticParams(max_linear_m_s=0.3)
    )
    assert gsm.scale(Twist(0.1, 0.1), 0.0) == Twist(0.1, 0.1)  # no delay measured yet
    for _ in range(100):
        gsm.on_rtt(1.0)
        gsm.on_frame_latency(0.5)
    assert gsm.loop_delay_s == pytest.approx(1.0, abs=1e-3)
    out = gsm.scale(Twist(0.2, 0.4), 1.0)
    assert gsm.gain == pytest.approx(0.5, abs=0.01)
    assert out.linear_x == pytest.approx(0.1, abs=0.002) and out.angular_z / out.linear_x == 2.0
    fast = GainScheduler(table, GsmOptions(), QuadraticParams(max_linear_m_s=0.3))
    fast.on_rtt(0.0)
    fast.on_frame_latency(0.0)
    out = fast.scale(Twist(0.25, 0.5), 0.0)
    assert out.linear_x == pytest.approx(0.3) and math.isclose(out.angular_z / out.linear_x, 2.0)
