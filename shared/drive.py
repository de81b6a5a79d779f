"""The differential drive of the reference UGV (DESIGN.md section 4), in one place.

Three parts of the system need it and must agree: the simulated UGV executes it
(``ugv_client.kinematics``), the GSM's predictor models it (``server.control.gsm``), and
the controller saturates its commands to its wheel-speed cap
(``server.control.quadratic``). Each is built from one :class:`DriveParams`, so a UGV
with another lag or another cap is described once.

Each wheel follows its commanded speed through a first-order motor lag, limited in
acceleration and in speed. :func:`wheel_step` is written so that numba can compile the
same source for the predictor's inner loop: one formula, two compilations.
"""

from __future__ import annotations

import math
from typing import Self

from pydantic import BaseModel, ConfigDict, Field

TRACK_M = 0.20
MAX_WHEEL_SPEED = 0.5  # m/s
MAX_WHEEL_ACCEL = 1.0  # m/s^2
MOTOR_LAG_S = 0.1


class DriveParams(BaseModel):
    """A differential drive's nominal parameters (the reference UGV's by default)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    track_m: float = Field(TRACK_M, gt=0.0, description="distance between the wheels")
    max_wheel_speed: float = Field(MAX_WHEEL_SPEED, gt=0.0, description="m/s")
    max_wheel_accel: float = Field(MAX_WHEEL_ACCEL, gt=0.0, description="m/s^2")
    motor_lag_s: float = Field(MOTOR_LAG_S, ge=0.0, description="first-order motor lag")

    @classmethod
    def of(cls, params: DriveParams) -> Self:
        """This model's fields taken from ``params`` (a subclass carries more: the UGV's
        body radius and noise, or the predictor's integration step)."""
        return cls.model_validate(params.model_dump(include=set(DriveParams.model_fields)))

    def drive(self) -> DriveParams:
        """Only the drive's parameters, whatever else this model carries."""
        return DriveParams.of(self)


def wheel_speeds(linear: float, angular: float, track_m: float) -> tuple[float, float]:
    """Left and right wheel speeds for a body twist (v, omega)."""
    return linear - angular * track_m / 2, linear + angular * track_m / 2


def wheel_targets(linear: float, angular: float, params: DriveParams) -> tuple[float, float]:
    """The wheels' set-points for a twist, each clamped to the wheel-speed cap."""
    cap = params.max_wheel_speed
    left, right = wheel_speeds(linear, angular, params.track_m)
    return max(-cap, min(cap, left)), max(-cap, min(cap, right))


def wheel_step(speed: float, target: float, dt: float, lag_s: float, accel: float) -> float:
    """One wheel's speed after ``dt`` towards ``target``: the first-order lag solved
    exactly over the step, then capped at ``accel`` (m/s^2)."""
    gain = 1.0 - math.exp(-dt / lag_s) if lag_s > 0 else 1.0
    limit = accel * dt
    return speed + max(-limit, min(limit, (target - speed) * gain))
