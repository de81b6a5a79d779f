import math

import pytest

from ugv_client.kinematics import DiffDrive, UGVParams, wheel_speeds, wrap_angle

QUIET = UGVParams(wheel_noise=0.0)


def test_straight_line_after_spin_up():
    ugv = DiffDrive((0.0, 0.0, 0.0), QUIET)
    ugv.advance(5.0, 0.2, 0.0)
    assert ugv.state.y == pytest.approx(0.0, abs=1e-9)
    # Lag and acceleration cost a little distance at the start, no more.
    assert 0.95 < ugv.state.x < 1.0
    assert ugv.state.twist(QUIET.track_m)[0] == pytest.approx(0.2, abs=1e-6)


def test_wheel_speed_limit():
    ugv = DiffDrive((0.0, 0.0, 0.0), QUIET)
    ugv.advance(3.0, 5.0, 0.0)
    assert ugv.state.v_left == pytest.approx(0.5) and ugv.state.v_right == pytest.approx(0.5)


def test_acceleration_limit():
    ugv = DiffDrive((0.0, 0.0, 0.0), UGVParams(wheel_noise=0.0, motor_lag_s=0.001))
    ugv.advance(0.2, 0.5, 0.0)
    assert ugv.state.v_left == pytest.approx(0.2, abs=1e-6)  # 1 m/s^2 for 0.2 s


def test_motor_lag_is_first_order():
    ugv = DiffDrive((0.0, 0.0, 0.0), UGVParams(wheel_noise=0.0, max_wheel_accel=100.0))
    ugv.advance(0.1, 0.1, 0.0)
    assert ugv.state.v_left == pytest.approx(0.1 * (1 - math.exp(-1)), rel=0.03)


def test_turn_in_place():
    ugv = DiffDrive((1.0, 1.0, 0.0), QUIET)
    ugv.advance(2.0, 0.0, 1.0)
    assert math.hypot(ugv.state.x - 1.0, ugv.state.y - 1.0) < 1e-9
    assert ugv.state.theta > 1.5


def test_arc_radius():
    ugv = DiffDrive((0.0, 0.0, 0.0), QUIET)
    ugv.advance(20.0, 0.1, 0.2)  # radius 0.5 m, centre (0, 0.5)
    assert math.hypot(ugv.state.x, ugv.state.y - 0.5) == pytest.approx(0.5, abs=0.01)


def test_noise_is_seeded():
    a, b, c = (DiffDrive((0.0, 0.0, 0.0), seed=s) for s in (1, 1, 2))
    for ugv in (a, b, c):
        ugv.advance(3.0, 0.3, 0.1)
    assert a.state.pose == b.state.pose
    assert a.state.pose != c.state.pose


def test_helpers():
    assert wheel_speeds(0.2, 1.0, 0.2) == pytest.approx((0.1, 0.3))
    assert wrap_angle(3 * math.pi) == pytest.approx(-math.pi)


def test_a_ugv_unlike_its_model_drives_as_its_mismatch_says():
    def after(params: UGVParams, seconds: float = 2.0) -> DiffDrive:
        ugv = DiffDrive((0.0, 0.0, 0.0), params, seed=3)
        for _ in range(int(seconds / 0.01)):
            ugv.advance(0.01, 0.3, 0.0)
        return ugv

    exact = dict(wheel_noise=0.0)
    nominal = after(UGVParams(**exact))
    slow = after(UGVParams(speed_scale=0.9, **exact))
    assert slow.state.x == pytest.approx(0.9 * nominal.state.x, rel=1e-6)
    # A slower motor lags further behind a step: less way made in the first 0.3 s.
    lazy, brisk = after(UGVParams(lag_scale=1.3, **exact), 0.3), after(UGVParams(**exact), 0.3)
    assert lazy.state.x < brisk.state.x
    # Slip bends a straight run (unlike white noise of the same size, it does not
    # average out), deterministically for the seed, and leaves runs without it alone.
    slipping = after(UGVParams(slip_noise=0.05, **exact))
    assert abs(slipping.state.y) > 1e-3 and abs(nominal.state.y) < 1e-9
    assert after(UGVParams(slip_noise=0.05, **exact)).state.y == slipping.state.y
    assert UGVParams().matches_model and not UGVParams(lag_scale=0.7).matches_model
