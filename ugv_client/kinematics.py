"""Differential-drive kinematics of the simulated UGV (DESIGN.md section 4).

Each wheel follows its commanded speed through the drive of :mod:`shared.drive` (a
first-order motor lag, limited in acceleration and in speed), with multiplicative speed
noise; the body integrates the resulting twist exactly over each step (an arc).
Deterministic for a seed.

A real UGV is never the model the server assumes of it. Three settings make the
simulated one differ from its nominal drive (which the GSM's predictor models): a motor
lag scaled by ``lag_scale``, wheel speeds scaled by ``speed_scale`` (a wrong wheel
radius, a sagging battery), and ``slip_noise``, a slowly varying loss or gain of traction
on each wheel (an Ornstein-Uhlenbeck process with time constant ``SLIP_TAU_S``), which,
unlike the white ``wheel_noise``, does not average out over a turn.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from pydantic import Field

from shared.drive import DriveParams, wheel_speeds, wheel_step, wheel_targets

__all__ = ["DiffDrive", "UGVParams", "UGVState", "wheel_speeds", "wrap_angle"]


class UGVParams(DriveParams):
    """The reference UGV: its drive, and what only the simulation needs (body, noise)."""

    radius_m: float = Field(0.10, gt=0.0)
    wheel_noise: float = Field(0.02, ge=0.0, description="relative speed noise (std)")
    dt_s: float = Field(0.01, gt=0.0, le=0.01, description="integration step (100 Hz or finer)")
    lag_scale: float = Field(
        1.0, gt=0.0, le=3.0, description="true motor lag over the nominal motor_lag_s"
    )
    speed_scale: float = Field(
        1.0, gt=0.0, le=2.0, description="true wheel speed over the commanded (and modelled)"
    )
    slip_noise: float = Field(
        0.0, ge=0.0, le=0.5, description="std of each wheel's slowly varying relative slip"
    )

    @property
    def matches_model(self) -> bool:
        """Whether the UGV drives as its nominal drive says (no mismatch set)."""
        return self.lag_scale == 1.0 and self.speed_scale == 1.0 and self.slip_noise == 0.0


SLIP_TAU_S = 0.5  # how slowly traction changes: about a wheel turn at cruising speed


@dataclass
class UGVState:
    x: float
    y: float
    theta: float
    v_left: float = 0.0  # actual wheel speeds, m/s
    v_right: float = 0.0

    @property
    def pose(self) -> tuple[float, float, float]:
        return self.x, self.y, self.theta

    def twist(self, track_m: float) -> tuple[float, float]:
        return (self.v_left + self.v_right) / 2, (self.v_right - self.v_left) / track_m


def wrap_angle(a: float) -> float:
    """An angle in [-pi, pi)."""
    return (a + math.pi) % (2 * math.pi) - math.pi


class DiffDrive:
    """The UGV's body: call :meth:`advance` with the twist it is executing."""

    def __init__(
        self, pose: tuple[float, float, float], params: UGVParams | None = None, seed: int = 0
    ):
        self.params = params or UGVParams()
        self.state = UGVState(*pose)
        self._rng = np.random.default_rng(seed)
        self._block: list[list[float]] = []
        self._next = 0
        # Its own generator: slip must not shift the wheel noise of runs without it.
        self._slip_rng = np.random.default_rng([seed, 0x511F])
        self._slip = [0.0, 0.0]

    def advance(self, duration_s: float, linear: float, angular: float) -> None:
        """Integrate ``duration_s`` seconds under a constant commanded twist."""
        p = self.params
        steps = max(1, math.ceil(duration_s / p.dt_s - 1e-9))
        dt = duration_s / steps
        target_l, target_r = wheel_targets(linear, angular, p)
        lag = p.motor_lag_s * p.lag_scale
        s = self.state
        for _ in range(steps):
            s.v_left = wheel_step(s.v_left, target_l, dt, lag, p.max_wheel_accel)
            s.v_right = wheel_step(s.v_right, target_r, dt, lag, p.max_wheel_accel)
            noise_l, noise_r = self._noise()
            if p.slip_noise > 0:
                slip_l, slip_r = self._slipping(dt)
                noise_l, noise_r = noise_l + slip_l, noise_r + slip_r
            scale = p.speed_scale
            vl, vr = scale * s.v_left * (1.0 + noise_l), scale * s.v_right * (1.0 + noise_r)
            self._move((vl + vr) / 2, (vr - vl) / p.track_m, dt)

    def _slipping(self, dt: float) -> tuple[float, float]:
        """Each wheel's relative slip after ``dt``: an exact Ornstein-Uhlenbeck step."""
        keep = math.exp(-dt / SLIP_TAU_S)
        spread = self.params.slip_noise * math.sqrt(1.0 - keep * keep)
        kick = self._slip_rng.normal(0.0, spread, 2)
        self._slip = [keep * self._slip[0] + kick[0], keep * self._slip[1] + kick[1]]
        return self._slip[0], self._slip[1]

    def _noise(self) -> tuple[float, float]:
        # Drawn in blocks: one generator call per step would dominate the cost.
        if self._next >= len(self._block):
            self._block = self._rng.normal(0.0, self.params.wheel_noise, (4096, 2)).tolist()
            self._next = 0
        pair = self._block[self._next]
        self._next += 1
        return pair[0], pair[1]

    def _move(self, v: float, w: float, dt: float) -> None:
        s = self.state
        if abs(w) < 1e-9:
            s.x += v * math.cos(s.theta) * dt
            s.y += v * math.sin(s.theta) * dt
        else:
            s.x += v / w * (math.sin(s.theta + w * dt) - math.sin(s.theta))
            s.y -= v / w * (math.cos(s.theta + w * dt) - math.cos(s.theta))
        s.theta = wrap_angle(s.theta + w * dt)
