"""Yoshizawa's quadratic-curve path-tracking controller with the paper's look-ahead.

Paper section II.B and eq. (8). In the robot frame (x forward, y left) the reference
point (e_x, e_y) is joined to the robot by the parabola y = A x^2, tangent to the
robot's heading. Then

    K = sign(e_x) * alpha / (1 + |A|),   v = K,   omega = 2 A |K|

so the robot slows on tight curves, and a reference behind it (e_x < 0) makes it back
up while turning toward it: the paper's turn-around manoeuvre (Fig. 14). As the paper
says, v and omega scale with the distance to the reference point: alpha = gain * d.

The look-ahead of eq. (8): d0 = d_max / (1 + beta |A_n|) and delta-L = ceil(d0 / G_D),
where A_n is the curvature toward the reference point at the full look-ahead d_max and
G_D is the length of one guidance step. A fixed delta-L mode serves Fig. 6-7.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Literal, Protocol

from pydantic import BaseModel, ConfigDict, Field

from server.planning.interfaces import Plan
from shared.drive import MAX_WHEEL_SPEED, TRACK_M, DriveParams, wheel_speeds

Pose = tuple[float, float, float]


@dataclass(frozen=True, slots=True)
class Twist:
    """A velocity command, as ROS users know it."""

    linear_x: float
    angular_z: float


STOP = Twist(0.0, 0.0)


@dataclass(frozen=True, slots=True)
class ControlOutput:
    twist: Twist
    reference_xy: tuple[float, float]
    steps: int  # delta-L used
    curvature: float  # A of the fitted parabola, 1/m
    lookahead_m: float  # d0


class Controller(Protocol):
    """Turns the estimated pose and a plan into a velocity command."""

    def compute(self, pose: Pose, plan: Plan) -> ControlOutput: ...


class QuadraticParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    gain_per_s: float = Field(0.6, gt=0.0, description="alpha = gain * distance to reference")
    lookahead: Literal["dynamic", "fixed"] = "dynamic"
    fixed_steps: int = Field(8, ge=1, le=1000, description="delta-L in fixed mode")
    d_max_m: float = Field(0.4, gt=0.0, description="longest look-ahead (paper Fig. 14)")
    beta: float = Field(1.0, ge=0.0, description="how much curvature shortens the look-ahead")
    max_linear_m_s: float = Field(0.3, gt=0.0)
    # The drive's, which commands are saturated to: build with for_drive().
    max_wheel_speed: float = Field(MAX_WHEEL_SPEED, gt=0.0)
    track_m: float = Field(TRACK_M, gt=0.0)

    def for_drive(self, drive: DriveParams) -> QuadraticParams:
        """These parameters with the wheel-speed cap and track of ``drive``."""
        return self.model_copy(
            update={"max_wheel_speed": drive.max_wheel_speed, "track_m": drive.track_m}
        )


def robot_frame(pose: Pose, point: tuple[float, float]) -> tuple[float, float]:
    """A world point in the robot frame (x forward, y left)."""
    x, y, theta = pose
    dx, dy = point[0] - x, point[1] - y
    c, s = math.cos(theta), math.sin(theta)
    return c * dx + s * dy, -s * dx + c * dy


def parabola(e_x: float, e_y: float) -> float:
    """A of y = A x^2 through (e_x, e_y); a point abeam is treated as just ahead."""
    distance = math.hypot(e_x, e_y)
    floor = 1e-3 * distance + 1e-9
    if abs(e_x) < floor:
        e_x = floor
    return e_y / (e_x * e_x)


def quadratic_twist(e_x: float, e_y: float, alpha: float) -> tuple[float, float]:
    """[10]'s law: v = K with K = sign(e_x) alpha / (1 + |A|), and omega = 2 A |K|.

    Ahead (e_x > 0) that is omega = 2 A K. Behind, the turn keeps its sign: the UGV backs
    up while swinging its front toward the reference, and drives forward once the
    reference is ahead, the paper's turn-around (Fig. 14). With omega = 2 A K it would
    reverse along the parabola all the way to the goal and never turn.
    """
    a = parabola(e_x, e_y)
    k = (1.0 if e_x >= 0 else -1.0) * alpha / (1.0 + abs(a))
    return k, 2.0 * a * abs(k)


def saturate(v: float, w: float, params: QuadraticParams) -> tuple[float, float]:
    """Scale (v, omega) together so no wheel and no linear speed exceeds its limit.

    Scaling both keeps omega / v, the curvature of the path.
    """
    left, right = wheel_speeds(v, w, params.track_m)
    scale = 1.0
    biggest = max(abs(left), abs(right))
    if biggest > params.max_wheel_speed:
        scale = params.max_wheel_speed / biggest
    if abs(v) * scale > params.max_linear_m_s:
        scale = params.max_linear_m_s / abs(v)
    return v * scale, w * scale


def dynamic_steps(curvature: float, step_m: float, params: QuadraticParams) -> tuple[int, float]:
    """Eq. (8): delta-L and d0 from the curvature A_n at the current position."""
    d0 = params.d_max_m / (1.0 + params.beta * abs(curvature))
    return max(1, math.ceil(d0 / step_m - 1e-9)), d0


class QuadraticCurveController:
    """The paper's controller; :meth:`compute` is pure (no state between calls)."""

    def __init__(self, params: QuadraticParams | None = None) -> None:
        self.params = params or QuadraticParams()

    def compute(self, pose: Pose, plan: Plan) -> ControlOutput:
        p = self.params
        x, y, _ = pose
        step_m = plan.step_m
        if p.lookahead == "dynamic":
            far = plan.reference_point(x, y, max(1, math.ceil(p.d_max_m / step_m - 1e-9)))
            steps, d0 = dynamic_steps(parabola(*robot_frame(pose, far)), step_m, p)
        else:
            steps, d0 = p.fixed_steps, p.fixed_steps * step_m
        ref = plan.reference_point(x, y, steps)
        e_x, e_y = robot_frame(pose, ref)
        distance = math.hypot(e_x, e_y)
        if distance < 1e-6:
            return ControlOutput(STOP, ref, steps, 0.0, d0)
        v, w = quadratic_twist(e_x, e_y, p.gain_per_s * distance)
        v, w = saturate(v, w, p)
        return ControlOutput(Twist(v, w), ref, steps, parabola(e_x, e_y), d0)
