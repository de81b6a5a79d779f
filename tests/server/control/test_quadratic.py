import math

import numpy as np
import pytest

from server.control.quadratic import (
    QuadraticCurveController,
    QuadraticParams,
    dynamic_steps,
    parabola,
    quadratic_twist,
    robot_frame,
    saturate,
)
from server.planning.hpf import HarmonicPlanner
from shared.geometry import GridGeometry
from ugv_client.kinematics import wheel_speeds


def test_robot_frame():
    assert robot_frame((1.0, 1.0, math.pi / 2), (1.0, 2.0)) == pytest.approx((1.0, 0.0))
    assert robot_frame((0.0, 0.0, 0.0), (-1.0, 0.5)) == pytest.approx((-1.0, 0.5))


def test_formulas_by_hand():
    # Reference 1 m ahead, 0.5 m left: y = A x^2 gives A = 0.5.
    assert parabola(1.0, 0.5) == pytest.approx(0.5)
    v, w = quadratic_twist(1.0, 0.5, alpha=0.3)
    assert v == pytest.approx(0.3 / 1.5)  # K = alpha / (1 + |A|)
    assert w == pytest.approx(2 * 0.5 * 0.3 / 1.5)  # omega = 2 A K
    v, w = quadratic_twist(2.0, -1.0, alpha=1.0)  # A = -0.25
    assert v == pytest.approx(1 / 1.25) and w == pytest.approx(-0.5 / 1.25)


def test_reverse_when_reference_is_behind():
    v, w = quadratic_twist(-1.0, 0.5, alpha=0.3)
    assert v == pytest.approx(-0.3 / 1.5)  # sign(e_x) = -1: drive backward
    # ...while turning toward the reference (left, counter-clockwise): omega = 2 A |K|.
    assert w == pytest.approx(2 * 0.5 * 0.3 / 1.5)
    _, w_right = quadratic_twist(-1.0, -0.5, alpha=0.3)
    assert w_right < 0


def test_turn_around_brings_the_reference_ahead():
    # Integrate the law with the reference fixed behind-left: the UGV must end up
    # facing it and driving forward (the paper's Fig. 14 manoeuvre).
    x, y, th = 0.0, 0.0, 0.0
    target = (-1.0, 0.6)
    for _ in range(4000):
        e_x, e_y = robot_frame((x, y, th), target)
        if math.hypot(e_x, e_y) < 0.05:
            break
        v, w = quadratic_twist(e_x, e_y, alpha=0.2)
        x += v * math.cos(th) * 0.01
        y += v * math.sin(th) * 0.01
        th += w * 0.01
        last_v = v
    assert math.hypot(x - target[0], y - target[1]) < 0.05
    assert last_v > 0  # it arrived driving forward


def test_reference_abeam_turns_on_the_spot():
    v, w = quadratic_twist(0.0, 0.2, alpha=0.2)
    assert abs(v) < 1e-3 and w > 0.3


def test_saturation_keeps_curvature():
    params = QuadraticParams(max_wheel_speed=0.5, max_linear_m_s=10.0)
    v, w = saturate(2.0, 4.0, params)
    left, right = wheel_speeds(v, w, params.track_m)
    assert max(abs(left), abs(right)) == pytest.approx(0.5)
    assert w / v == pytest.approx(2.0)
    assert saturate(0.1, 0.1, params) == (0.1, 0.1)
    v, w = saturate(1.0, 0.0, QuadraticParams(max_linear_m_s=0.3))
    assert v == pytest.approx(0.3) and w == 0.0


def test_dynamic_lookahead_eq8():
    params = QuadraticParams(d_max_m=0.4, beta=1.0)
    assert dynamic_steps(0.0, 0.0125, params) == (32, pytest.approx(0.4))
    assert dynamic_steps(1.0, 0.0125, params) == (16, pytest.approx(0.2))
    assert dynamic_steps(3.0, 0.0125, params)[0] == 8
    assert dynamic_steps(1e9, 0.0125, params)[0] == 1  # never below one step


def straight_plan():
    free = np.ones((40, 80), bool)
    geo = GridGeometry(40, 80, 0.05)
    return HarmonicPlanner(free, geo).plan((0.5, 1.0), (3.5, 1.0))


def test_controller_on_a_real_field():
    plan = straight_plan()
    ctl = QuadraticCurveController(QuadraticParams(lookahead="fixed", fixed_steps=6))
    out = ctl.compute((0.5, 1.0, 0.0), plan)
    assert out.steps == 6
    assert out.twist.linear_x > 0 and abs(out.twist.angular_z) < 0.05
    assert out.reference_xy[0] == pytest.approx(0.5 + 6 * 0.05, abs=0.02)
    # Facing away from the goal: the reference is behind, so it reverses.
    back = ctl.compute((1.5, 1.0, math.pi * 0.9), plan)
    assert back.twist.linear_x < 0
    dynamic = QuadraticCurveController().compute((0.5, 1.0, 0.0), plan)
    assert dynamic.steps == 8  # d_max 0.4 m over 5 cm steps on a straight field
