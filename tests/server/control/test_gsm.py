import itertools
import math

import pytest

from server.control.gsm import (
    DelayEstimator,
    DriveModel,
    FeedbackPreprocessor,
    GainSchedule,
    GainScheduler,
    GsmOptions,
    PredictionCheck,
    TrustSchedule,
)
from server.control.quadratic import QuadraticParams, Twist
from ugv_client.kinematics import DiffDrive, UGVParams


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


def test_driven_prediction_follows_the_first_order_lag():
    # A cap so high it never binds: the wheels are a pure first-order lag, so from rest a
    # step to v covers v * (t - lag * (1 - exp(-t / lag))), not v * t.
    drive = DriveModel(max_wheel_accel=1e6, motor_lag_s=0.1, step_s=0.001)
    pre = FeedbackPreprocessor(drive=drive)
    pre.record(0.0, Twist(0.2, 0.0))
    x, y, th = pre.predict((0.0, 0.0, 0.0), t_capture=0.0, now=0.5, command_delay_s=0.0)
    expected = 0.2 * (0.5 - 0.1 * (1 - math.exp(-5.0)))
    assert x == pytest.approx(expected, abs=2e-4) and y == 0.0 and th == 0.0
    ideal = FeedbackPreprocessor()
    ideal.record(0.0, Twist(0.2, 0.0))
    ideal_x = ideal.predict((0.0, 0.0, 0.0), 0.0, 0.5, 0.0)[0]
    assert ideal_x > x + 0.019  # the ideal unicycle runs ahead by about v * lag


def test_driven_prediction_respects_the_acceleration_cap():
    # No lag, 0.5 m/s^2: from rest to 0.2 m/s takes 0.4 s, covering a t^2 / 2 = 4 cm.
    drive = DriveModel(max_wheel_accel=0.5, motor_lag_s=0.0)
    pre = FeedbackPreprocessor(drive=drive)
    pre.record(1.0, Twist(0.2, 0.0))
    # Within one step's worth (a * 0.4 s * dt / 2 = 1 mm): each step moves at the speed
    # reached at its end, as the UGV's own integration does.
    x, _, _ = pre.predict((0.0, 0.0, 0.0), t_capture=1.1, now=1.4, command_delay_s=0.1)
    assert x == pytest.approx(0.5 * 0.5 * 0.4**2, abs=1.1e-3)
    x2, _, _ = pre.predict((0.0, 0.0, 0.0), t_capture=1.1, now=1.9, command_delay_s=0.1)
    assert x2 - x == pytest.approx(0.2 * 0.5, abs=1e-9)  # then at full speed


def test_driven_prediction_starts_from_the_wheels_at_capture():
    # Captured mid-run: the wheels are already up to speed, reconstructed from the
    # commands before the capture; at steady state the lag changes nothing.
    drive = DriveModel()
    pre = FeedbackPreprocessor(drive=drive)
    for k in range(40):
        pre.record(k / 15, Twist(0.2, 0.5))
    ideal = FeedbackPreprocessor()
    ideal.sent.extend(pre.sent)
    got = pre.predict((1.0, 1.0, 0.3), t_capture=2.0, now=2.4, command_delay_s=0.3)
    assert got == pytest.approx(ideal.predict((1.0, 1.0, 0.3), 2.0, 2.4, 0.3), abs=1e-6)

    # A stop in flight: the UGV coasts on, over a little more than a lag (the cap binds
    # at first), where the ideal unicycle would halt at once.
    pre, ideal = FeedbackPreprocessor(drive=drive), FeedbackPreprocessor()
    for k in range(40):
        pre.record(k / 15, Twist(0.2, 0.0))
        ideal.record(k / 15, Twist(0.2, 0.0))
    pre.record(2.7, Twist(0.0, 0.0))
    ideal.record(2.7, Twist(0.0, 0.0))
    got = pre.predict((0.0, 0.0, 0.0), t_capture=2.0, now=3.5, command_delay_s=0.3)
    want = ideal.predict((0.0, 0.0, 0.0), 2.0, 3.5, 0.3)
    assert want[0] == pytest.approx(0.2 * 1.0)
    assert 0.2 * 0.1 < got[0] - want[0] < 0.2 * 0.15


def test_drive_model_validates():
    with pytest.raises(ValueError):
        DriveModel(max_wheel_accel=0.0)
    with pytest.raises(ValueError):
        DriveModel(motor_lag_s=-0.1)


def test_horizon_uses_the_camera_link_until_the_first_round_trip():
    gsm = GainScheduler(GainSchedule((0.0,), (1.0,)), GsmOptions(schedule=False))
    assert gsm.command_delay_s == 0.0
    gsm.on_frame_latency(0.6)
    assert gsm.command_delay_s == pytest.approx(0.6)  # no RTT yet: as slow as the camera
    gsm.on_rtt(0.8)
    assert gsm.command_delay_s == pytest.approx(0.4)  # then half the measured RTT
    # prepare() predicts over that horizon, through the default (reference UGV) drive.
    gsm.scale(Twist(0.2, 0.0), 0.0)
    x, _, _ = gsm.prepare((0.0, 0.0, 0.0), t_capture=0.0, now=1.0)
    want = FeedbackPreprocessor(drive=DriveModel())
    want.record(0.0, Twist(0.2, 0.0))
    assert x == pytest.approx(want.predict((0.0, 0.0, 0.0), 0.0, 1.0, 0.4)[0])
    assert 0.2 * 1.0 - 0.03 < x < 0.2 * 1.0 - 0.015  # started at 0.4 s, lagging ~0.1 s


def test_driven_prediction_matches_the_noise_free_ugv():
    # The UGV's own simulator, noise off, executes varying commands, each acting 0.3 s
    # after it was sent; seen mid-manoeuvre at 2.0 s (wheels far from settled), the
    # prediction to 3.2 s lands where the UGV does. The ideal unicycle misses by cm.
    delay, period = 0.3, 1 / 15
    commands = [Twist(0.25 * math.sin(k / 3) + 0.05, 1.5 * math.cos(k / 2)) for k in range(48)]
    body = DiffDrive((0.0, 0.0, 0.0), UGVParams(wheel_noise=0.0))
    seen: tuple[float, float, float] | None = None
    t = 0.0
    for k in range(-1, len(commands)):
        t_next = min((k + 1) * period + delay, 3.2)
        for t_edge in sorted({t_next, 2.0} if t < 2.0 < t_next else {t_next}):
            cmd = commands[k] if k >= 0 else Twist(0.0, 0.0)
            body.advance(t_edge - t, cmd.linear_x, cmd.angular_z)
            t = t_edge
            if t == 2.0:
                seen = body.state.pose
        if t >= 3.2:
            break
    assert seen is not None
    driven, ideal = FeedbackPreprocessor(drive=DriveModel()), FeedbackPreprocessor()
    for k, cmd in enumerate(commands):
        if k * period < 2.9:  # sent by now = 2.9 s
            driven.record(k * period, cmd)
            ideal.record(k * period, cmd)
    got = driven.predict(seen, t_capture=2.0, now=2.9, command_delay_s=delay)
    assert math.dist(got[:2], body.state.pose[:2]) < 5e-4
    miss = ideal.predict(seen, 2.0, 2.9, delay)
    assert math.dist(miss[:2], body.state.pose[:2]) > 1e-2


def test_gsm_options_are_frozen_and_validated():
    import pydantic
    import pytest

    options = GsmOptions(schedule=True, predict=False)
    with pytest.raises(pydantic.ValidationError):
        options.predict = True  # type: ignore[misc]
    with pytest.raises(pydantic.ValidationError):
        GsmOptions(schedul=True)  # type: ignore[call-arg]
    assert GsmOptions.from_variant((False, True)) == GsmOptions(schedule=False, predict=True)


def test_trust_schedule_is_bilinear_clamped_and_assumes_the_worst_before_a_check():
    t = TrustSchedule((0.0, 2.0), (1.0, 5.0), ((3.0, 1.0), (2.0, 0.5)))
    assert t.gain(0.0, 1.0) == 3.0 and t.gain(2.0, 5.0) == 0.5
    assert t.gain(1.0, 3.0) == pytest.approx((2.0 + 1.25) / 2)  # midway on both axes
    assert t.gain(-1.0, 0.0) == 3.0 and t.gain(9.0, 99.0) == 0.5  # clamped
    assert t.gain(0.0, None) == t.gain(0.0, 5.0)  # untested trust: the largest error
    assert TrustSchedule.from_dict(t.to_dict()) == t
    with pytest.raises(ValueError, match="a gain per error"):
        TrustSchedule((0.0,), (1.0, 2.0), ((1.0,),))
    with pytest.raises(ValueError, match="errors must increase"):
        TrustSchedule((0.0,), (2.0, 1.0), ((1.0, 1.0),))


def test_packaged_tables_load_per_variant_and_fall_where_they_should():
    """GSM alone: the gain never rises with the delay. With prediction: never with the
    delay at a given trust, nor with the prediction's error at a given delay."""
    alone = GainSchedule.packaged()
    assert all(b <= a for a, b in zip(alone.gains, alone.gains[1:], strict=False))
    trust = TrustSchedule.packaged()
    assert "command" in trust.meta and len(trust.delays_s) >= 2 and len(trust.errors_cm) >= 2
    for row in trust.gains:
        assert all(b <= a for a, b in itertools.pairwise(row)), row
    for j in range(len(trust.errors_cm)):
        column = [row[j] for row in trust.gains]
        assert all(b <= a for a, b in itertools.pairwise(column)), column
    # Each variant's scheduler loads its own table.
    assert isinstance(GainScheduler(options=GsmOptions(predict=True)).table, TrustSchedule)
    assert isinstance(GainScheduler(options=GsmOptions(predict=False)).table, GainSchedule)


def test_prediction_check_compares_each_prediction_with_the_pose_seen_then():
    check = PredictionCheck()
    assert check.error_cm is None
    check.seen(0.0, (0.0, 0.0, 0.0))
    # Predicted: at t = 0.5 the UGV is at x = 0.52 m; frames at 0.4 and 0.6 see it at
    # 0.40 and 0.60, so at 0.5 it was at 0.50: 2 cm off.
    check.expect(0.5, (0.52, 0.0, 0.0))
    check.seen(0.4, (0.40, 0.0, 0.0))
    assert check.checked == 0  # no frame after 0.5 yet
    check.seen(0.6, (0.60, 0.0, 0.0))
    assert check.checked == 1 and check.error_cm == pytest.approx(2.0)
    assert check.worst_cm == pytest.approx(2.0)
    check.expect(0.55, (0.0, 0.0, 0.0))  # for a time already checked past: ignored
    check.expect(0.7, (0.70, 0.0, 0.0))
    check.forget()  # the UGV was lost: nothing in flight can be checked
    check.seen(0.8, (0.80, 0.0, 0.0))
    check.seen(0.9, (0.90, 0.0, 0.0))
    assert check.checked == 1


def test_a_prediction_that_keeps_missing_lowers_the_gain():
    """With prediction the gain follows trust: the same delay, a worse prediction, a
    lower gain (the GSM's original job, now for the predicted loop)."""
    table = TrustSchedule((0.0, 2.0), (0.5, 8.0), ((3.0, 1.0), (3.0, 1.0)))
    gsm = GainScheduler(table, GsmOptions(), QuadraticParams())
    gsm.on_rtt(1.0)
    gsm.on_frame_latency(0.5)
    for k in range(40):  # the UGV is seen exactly where it was predicted to be
        t = 0.1 * k
        gsm.check.expect(t, (0.1 * t, 0.0, 0.0))
        gsm.on_seen((0.1 * t, 0.0, 0.0), t)
    gsm.scale(Twist(0.1, 0.0), now=4.0)
    trusted = gsm.gain
    for k in range(40, 200):  # now every prediction is 10 cm ahead
        t = 0.1 * k
        gsm.check.expect(t, (0.1 * t + 0.1, 0.0, 0.0))
        gsm.on_seen((0.1 * t, 0.0, 0.0), t)
    gsm.scale(Twist(0.1, 0.0), now=20.0)
    assert trusted == pytest.approx(3.0, abs=0.05) and gsm.gain < 1.1
