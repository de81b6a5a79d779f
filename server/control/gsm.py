"""The Gain Scheduler Middleware (Tipsuwan and Chow 2004, the paper's ref. [11]).

Three small pure parts sit around an unchanged controller:

* :class:`DelayEstimator`, the network traffic estimator: a smoothed delay and its
  variability, the way TCP keeps SRTT and RTTVAR (RFC 6298), and a conservative bound
  ``srtt + k * rttvar`` to schedule on.
* :class:`GainSchedule`, the gain scheduler's table: the gain beta(tau) that scales the
  controller's output (v, omega), interpolated from a table computed offline by
  ``ispace calibrate-gsm`` and shipped as package data.
* :class:`FeedbackPreprocessor`: drops stale and out-of-order frames and, beyond the
  paper, predicts the UGV's pose forward to the moment the new command takes effect,
  from the measured delays and the commands already sent (Smith-predictor style).

With prediction the loop needs another schedule: a predicted loop at 1.2 s behaves
almost like one without delay, so the delay alone says little about how hard it may be
driven. :class:`TrustSchedule` indexes the gain by the delay *and* by how far the
prediction can be trusted, which :class:`PredictionCheck` measures: each prediction is
compared with the pose later seen at the time it was made for. A drive that differs
from the model, jitter and lost frames all show there, and the gain falls with them.

:class:`GainScheduler` joins them; the Navigator calls it around its controller.
"""

from __future__ import annotations

import itertools
import json
import math
from collections import deque
from dataclasses import dataclass, field
from importlib import resources
from typing import Any

import numba
import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from server.control.quadratic import QuadraticParams, Twist, saturate
from shared.drive import DriveParams, wheel_step, wheel_targets

Pose = tuple[float, float, float]


class DelayEstimator:
    """Smoothed delay (s) and its variability; RFC 6298's gains by default."""

    def __init__(self, alpha: float = 1 / 8, beta: float = 1 / 4, k: float = 4.0) -> None:
        self.alpha, self.beta, self.k = alpha, beta, k
        self.srtt: float | None = None
        self.rttvar = 0.0
        self.samples = 0

    def update(self, sample_s: float) -> None:
        if not math.isfinite(sample_s) or sample_s < 0:
            return
        self.samples += 1
        if self.srtt is None:
            self.srtt, self.rttvar = sample_s, sample_s / 2
            return
        self.rttvar = (1 - self.beta) * self.rttvar + self.beta * abs(self.srtt - sample_s)
        self.srtt = (1 - self.alpha) * self.srtt + self.alpha * sample_s

    @property
    def bound(self) -> float | None:
        """A conservative delay to schedule on: srtt + k * rttvar."""
        return None if self.srtt is None else self.srtt + self.k * self.rttvar


def _table_text() -> dict[str, Any]:
    text = resources.files("server.control").joinpath("gsm_table.json").read_text()
    data: dict[str, Any] = json.loads(text)
    return data


def _increasing(values: tuple[float, ...], what: str) -> None:
    if any(b <= a for a, b in itertools.pairwise(values)):
        raise ValueError(f"schedule {what} must increase")


def _valid_gains(gains: tuple[float, ...]) -> None:
    if any(not (g > 0 and math.isfinite(g)) for g in gains):
        raise ValueError("gains must be positive and finite")


@dataclass(frozen=True)
class GainSchedule:
    """beta(tau): gains at increasing loop delays, linearly interpolated, clamped.

    The schedule of GSM without prediction (Tipsuwan and Chow's), and of a fixed gain.
    """

    delays_s: tuple[float, ...]
    gains: tuple[float, ...]
    meta: dict[str, Any] = field(default_factory=dict, compare=False)

    def __post_init__(self) -> None:
        if len(self.delays_s) != len(self.gains) or not self.delays_s:
            raise ValueError("a gain schedule needs as many gains as delays, at least one")
        _increasing(self.delays_s, "delays")
        _valid_gains(self.gains)

    def gain(self, delay_s: float, error_cm: float | None = None) -> float:
        """The gain at a loop delay; a prediction's error does not enter this schedule."""
        return float(np.interp(delay_s, self.delays_s, self.gains))

    @classmethod
    def packaged(cls) -> GainSchedule:
        """The table shipped with the package (made by ``ispace calibrate-gsm``)."""
        data = _table_text()
        return cls.from_dict(data.get("gsm", data))

    @classmethod
    def from_json(cls, text: str) -> GainSchedule:
        return cls.from_dict(json.loads(text))

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> GainSchedule:
        return cls(tuple(data["delays_s"]), tuple(data["gains"]), data.get("meta", {}))

    def to_dict(self) -> dict[str, Any]:
        return {"delays_s": list(self.delays_s), "gains": list(self.gains), "meta": self.meta}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)


@dataclass(frozen=True)
class TrustSchedule:
    """beta(tau, e): the gain of the predicted loop, by loop delay and prediction error.

    ``gains[i][j]`` is the gain at ``delays_s[i]`` when the prediction's measured error
    (:class:`PredictionCheck`) is ``errors_cm[j]``; bilinear in between, clamped at the
    edges. Before any prediction has been checked (a loop delay after the UGV first
    moves) the error is unknown: ``prior_cm[i]`` is assumed, the error calibration
    measured for a UGV that drives as the model says (the Smith predictor's premise,
    until the checks say otherwise); without priors, the largest tabled error.
    """

    delays_s: tuple[float, ...]
    errors_cm: tuple[float, ...]
    gains: tuple[tuple[float, ...], ...]
    meta: dict[str, Any] = field(default_factory=dict, compare=False)
    prior_cm: tuple[float, ...] = ()

    def __post_init__(self) -> None:
        if not self.delays_s or not self.errors_cm or len(self.gains) != len(self.delays_s):
            raise ValueError("a trust schedule needs a row of gains per delay, at least one")
        if any(len(row) != len(self.errors_cm) for row in self.gains):
            raise ValueError("each row of a trust schedule needs a gain per error")
        _increasing(self.delays_s, "delays")
        _increasing(self.errors_cm, "errors")
        for row in self.gains:
            _valid_gains(row)
        if self.prior_cm and len(self.prior_cm) != len(self.delays_s):
            raise ValueError("a trust schedule's priors need one error per delay")
        if any(not (e >= 0 and math.isfinite(e)) for e in self.prior_cm):
            raise ValueError("prior errors must be finite and not negative")

    def gain(self, delay_s: float, error_cm: float | None = None) -> float:
        if error_cm is None:
            priors = self.prior_cm or (self.errors_cm[-1],) * len(self.delays_s)
            error_cm = float(np.interp(delay_s, self.delays_s, priors))
        by_error = [float(np.interp(error_cm, self.errors_cm, row)) for row in self.gains]
        return float(np.interp(delay_s, self.delays_s, by_error))

    @classmethod
    def packaged(cls) -> TrustSchedule:
        """The predicted loop's table shipped with the package (``ispace calibrate-gsm``)."""
        return cls.from_dict(_table_text()["gsm+predict"])

    @classmethod
    def from_dict(cls, data: dict[str, Any]) -> TrustSchedule:
        return cls(
            tuple(data["delays_s"]),
            tuple(data["errors_cm"]),
            tuple(tuple(row) for row in data["gains"]),
            data.get("meta", {}),
            tuple(data.get("prior_cm", ())),
        )

    def to_dict(self) -> dict[str, Any]:
        return {
            "delays_s": list(self.delays_s),
            "errors_cm": list(self.errors_cm),
            "gains": [list(row) for row in self.gains],
            "prior_cm": list(self.prior_cm),
            "meta": self.meta,
        }


Schedule = GainSchedule | TrustSchedule


class PredictionCheck:
    """How far the pose prediction can be trusted, measured against what is later seen.

    Each prediction is kept with the time it is for. When frames captured on both sides
    of that time have been seen, the pose seen then (interpolated between the two) is
    compared with the prediction, and the distance feeds a smoothed error and its
    variability, as :class:`DelayEstimator` smooths delays. ``error_cm`` is the
    smoothed error; None until a prediction has been checked.
    Only the position is compared: the heading's error shows in the position a moment
    later, while the camera's heading noise would only blur the measure.
    """

    def __init__(self, alpha: float = 1 / 32, beta: float = 1 / 16, k: float = 2.0) -> None:
        # Slow smoothing (about 2 s at 15 Hz): one bad frame must not cost the gain, a
        # drive that keeps missing must.
        self._pending: deque[tuple[float, float, float]] = deque(maxlen=256)
        self._seen: tuple[float, float, float] | None = None  # (t, x, y) of the last frame
        self.errors = DelayEstimator(alpha, beta, k)
        self.checked = 0  # for reports: how many were checked, their sum and the worst
        self.total_cm = 0.0
        self.worst_cm = 0.0

    def expect(self, t: float, pose: Pose) -> None:
        """A prediction of the pose at ``t``."""
        if self._pending and t <= self._pending[-1][0]:
            return  # a prediction for no later a time adds nothing to check
        self._pending.append((t, pose[0], pose[1]))

    def seen(self, t_capture: float, pose: Pose) -> None:
        """A pose seen in a frame captured at ``t_capture`` (frames come in order)."""
        now = (t_capture, pose[0], pose[1])
        last, self._seen = self._seen, now
        if last is None or t_capture <= last[0]:
            return
        t0, x0, y0 = last
        while self._pending and self._pending[0][0] <= t_capture:
            t, px, py = self._pending.popleft()
            if t < t0:
                continue  # made for a time before the last frame: no frame pair around it
            f = (t - t0) / (t_capture - t0)
            x, y = x0 + f * (now[1] - x0), y0 + f * (now[2] - y0)
            error = 100.0 * math.hypot(px - x, py - y)
            self.errors.update(error)
            self.checked += 1
            self.total_cm += error
            self.worst_cm = max(self.worst_cm, error)

    def forget(self) -> None:
        """The predictions in flight cannot be checked (the UGV was lost, or stopped)."""
        self._pending.clear()
        self._seen = None

    @property
    def error_cm(self) -> float | None:
        """The smoothed error (cm): the measure ``ispace calibrate-gsm`` bins its runs
        by (their mean checked error), so that the table and its index agree."""
        return self.errors.srtt


@dataclass(frozen=True, slots=True)
class SentCommand:
    t_sent: float
    linear_x: float
    angular_z: float
    wheels: tuple[float, float] = (0.0, 0.0)  # the drive model's set-points, if any


class DriveModel(DriveParams):
    """The UGV's drive as the predictor models it (the plant model of a Smith predictor).

    Each wheel follows its commanded speed through a first-order lag, capped in speed and
    in acceleration: the drive of :mod:`shared.drive`, with the UGV's nominal parameters
    (build it with ``DriveModel.of(params)``). The commanded twist is therefore not the
    executed one: after a step in the command the wheels need about ``motor_lag_s`` (more
    when the acceleration cap binds) to follow, so a predictor that assumed an instant
    response would run ahead of the UGV by roughly ``v * motor_lag_s`` and mistime every
    turn by as much.
    """

    step_s: float = Field(0.01, gt=0.0, description="integration step, as the UGV's own")

    @property
    def settle_s(self) -> float:
        """Time after which the wheels have forgotten their state: five lags plus a full
        reversal at the acceleration cap. Simulating this far back from the frame's
        capture makes the unknown initial wheel speeds irrelevant."""
        return 5 * self.motor_lag_s + 2 * self.max_wheel_speed / self.max_wheel_accel

    def targets(self, linear: float, angular: float) -> tuple[float, float]:
        """Left and right wheel set-points for a twist, clamped to the wheel speed cap."""
        return wheel_targets(linear, angular, self)

    def wheels(
        self, left: float, right: float, target: tuple[float, float], dt: float
    ) -> tuple[float, float]:
        """Both wheels after ``dt``: the first-order lag solved exactly, then the accel cap."""
        out: tuple[float, float] = _wheel_step(
            left, right, target[0], target[1], dt, self.motor_lag_s, self.max_wheel_accel
        )
        return out


class FeedbackPreprocessor:
    """Frame filter and pose predictor.

    ``accept`` discards frames older than the newest one seen. ``predict`` integrates the
    UGV's motion from the frame's capture time to when the next command will act,
    replaying the commands already sent, each taking effect one command-link delay after
    it was sent, through the drive model's wheel dynamics (or, with ``drive=None``, as an
    ideal unicycle that executes each command the instant it arrives).
    """

    def __init__(self, history: int = 96, drive: DriveModel | None = None) -> None:
        # 96 commands: over 6 s at 15 Hz, enough for the longest delays plus settle_s.
        self._source = 0
        self._newest_seq = -1
        self._newest_capture = -math.inf
        self.sent: deque[SentCommand] = deque(maxlen=history)
        self.drive = drive
        self.dropped = 0

    def accept(self, seq: int, t_capture: float, source: int = 0) -> bool:
        """Whether a frame is newer than every one seen. Frame numbers count per
        ``source`` (a camera connection, which numbers from 1 again when it reconnects);
        capture times, on the server's clock, compare across sources."""
        if source != self._source:
            self._source, self._newest_seq = source, -1
        if seq <= self._newest_seq or t_capture < self._newest_capture:
            self.dropped += 1
            return False
        self._newest_seq, self._newest_capture = seq, t_capture
        return True

    def record(self, t_sent: float, twist: Twist) -> None:
        # The wheel set-points once per command, not once per command per frame.
        wheels = self.drive.targets(twist.linear_x, twist.angular_z) if self.drive else (0.0, 0.0)
        self.sent.append(SentCommand(t_sent, twist.linear_x, twist.angular_z, wheels))

    def predict(self, pose: Pose, t_capture: float, now: float, command_delay_s: float) -> Pose:
        """The pose at ``now + command_delay_s``, from the pose seen at ``t_capture``."""
        t_effect = now + command_delay_s
        if t_effect <= t_capture:
            return pose
        if self.drive is not None:
            return self._predict_driven(pose, t_capture, t_effect, command_delay_s, self.drive)
        # Piecewise-constant twist: command i acts from t_sent_i + delay to the next one.
        starts = [c.t_sent + command_delay_s for c in self.sent]
        x, y, th = pose
        t = t_capture
        v, w = 0.0, 0.0
        for i, cmd in enumerate(self.sent):
            if starts[i] <= t_capture:
                v, w = cmd.linear_x, cmd.angular_z
        for i, cmd in enumerate(self.sent):
            if starts[i] <= t_capture:
                continue
            t_next = min(starts[i], t_effect)
            x, y, th = _integrate(x, y, th, v, w, t_next - t)
            t = t_next
            v, w = cmd.linear_x, cmd.angular_z
            if t >= t_effect:
                break
        if t < t_effect:
            x, y, th = _integrate(x, y, th, v, w, t_effect - t)
        return x, y, th

    def _predict_driven(
        self, pose: Pose, t_capture: float, t_effect: float, delay_s: float, drive: DriveModel
    ) -> Pose:
        """``predict`` through the wheel dynamics.

        The wheel speeds at capture time are not measured, so they are reconstructed: the
        wheels are run through the same commands from ``settle_s`` before the capture,
        starting settled at the command then acting (its initial error has decayed by the
        capture). From the capture on, the body integrates the executed twist, an arc per
        step, as the UGV does.
        """
        t0 = t_capture - drive.settle_s
        # Command switches as (time it acts, left and right wheel set-points).
        switches = [(c.t_sent + delay_s, c.wheels) for c in self.sent]
        # The set-point acting at t0: the last one switched on by then; before the first
        # command we know of, the UGV was at rest unless the history has overflowed.
        target = (0.0, 0.0)
        if switches and self.sent.maxlen is not None and len(self.sent) == self.sent.maxlen:
            target = switches[0][1]
        later: list[tuple[float, tuple[float, float]]] = []
        for t_on, wheels in switches:
            if t_on <= t0:
                target = wheels
            elif t_on < t_effect:
                later.append((t_on, wheels))
        # Boundaries of the piecewise-constant set-point, plus the capture (where the body
        # starts moving from the seen pose) and the end of the horizon.
        edges = sorted([*later, (t_capture, None), (t_effect, None)], key=lambda e: e[0])
        times = np.array([e[0] for e in edges])
        switch = np.array([e[1] is not None for e in edges])
        targets = np.array([e[1] if e[1] is not None else (0.0, 0.0) for e in edges])
        out: Pose = _roll_out(
            times, switch, targets, t0, t_capture, target[0], target[1], *pose,
            drive.motor_lag_s, drive.max_wheel_accel, drive.track_m, drive.step_s,
        )  # fmt: skip
        return out


@numba.njit(cache=True)
def _integrate(x: float, y: float, th: float, v: float, w: float, dt: float) -> Pose:
    """The unicycle over ``dt`` under a constant twist: an exact arc."""
    if dt <= 0:
        return x, y, th
    if abs(w) < 1e-9:
        return x + v * math.cos(th) * dt, y + v * math.sin(th) * dt, th
    return (
        x + v / w * (math.sin(th + w * dt) - math.sin(th)),
        y - v / w * (math.cos(th + w * dt) - math.cos(th)),
        math.atan2(math.sin(th + w * dt), math.cos(th + w * dt)),
    )


# The UGV's own wheel model (shared.drive), compiled for the predictor's inner loop.
_wheel = numba.njit(cache=True)(wheel_step)


@numba.njit(cache=True)
def _wheel_step(
    left: float, right: float, target_l: float, target_r: float, dt: float, lag: float,
    accel: float,
) -> tuple[float, float]:  # fmt: skip
    """Both wheels after ``dt`` towards their set-points."""
    return _wheel(left, target_l, dt, lag, accel), _wheel(right, target_r, dt, lag, accel)


@numba.njit(cache=True)
def _roll_out(
    times: np.ndarray, switch: np.ndarray, targets: np.ndarray, t0: float, t_capture: float,
    left: float, right: float, x: float, y: float, th: float, lag: float, accel: float,
    track: float, step: float,
) -> Pose:  # fmt: skip
    """Run the wheels from ``t0`` (settled at their set-point) through the set-point
    switches at ``times``; from ``t_capture`` on, move the body from (x, y, th) with the
    executed twist. Compiled: it is ~150 small steps per frame on the control path."""
    target_l, target_r = left, right
    t = t0
    for i in range(times.size):
        while t < times[i] - 1e-12:
            dt = min(step, times[i] - t)
            left, right = _wheel_step(left, right, target_l, target_r, dt, lag, accel)
            if t >= t_capture - 1e-12:
                x, y, th = _integrate(x, y, th, (left + right) / 2, (right - left) / track, dt)
            t += dt
        if switch[i]:
            target_l, target_r = targets[i, 0], targets[i, 1]
    return x, y, th


def _loop(camera_s: float | None, rtt_s: float | None) -> float | None:
    """Camera link one way plus half the command link's round trip (None: nothing yet)."""
    if camera_s is None and rtt_s is None:
        return None
    return (camera_s or 0.0) + (rtt_s or 0.0) / 2


class GsmOptions(BaseModel):
    """Which parts are on: the four variants of ``ispace experiment gsm``."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    schedule: bool = True
    predict: bool = True

    @classmethod
    def from_variant(cls, variant: tuple[bool, bool]) -> GsmOptions:
        """From a ``(schedule, predict)`` pair, as ``GSM_VARIANTS`` lists them."""
        return cls(schedule=variant[0], predict=variant[1])


class GainScheduler:
    """The middleware as the Navigator sees it.

    Feed it round-trip times (``on_rtt``), camera-link latencies (``on_frame_latency``)
    and the poses seen (``on_seen``); around each control step call ``prepare`` (may
    predict the pose) and ``scale`` (applies beta to the command and remembers it for
    prediction). Without a schedule given it loads the packaged one of its variant: the
    delay's schedule alone, or, with prediction, the schedule by delay and trust.
    """

    def __init__(
        self,
        schedule: Schedule | None = None,
        options: GsmOptions | None = None,
        limits: QuadraticParams | None = None,
        drive: DriveModel | None = None,
    ) -> None:
        self.options = options or GsmOptions()
        self.table: Schedule = schedule or (
            TrustSchedule.packaged() if self.options.predict else GainSchedule.packaged()
        )
        self.limits = limits or QuadraticParams()
        self.rtt = DelayEstimator()
        self.camera_latency = DelayEstimator()
        self.preprocessor = FeedbackPreprocessor(drive=drive or DriveModel())
        self.check = PredictionCheck()
        self.gain = 1.0

    def on_rtt(self, rtt_s: float) -> None:
        self.rtt.update(rtt_s)

    def on_frame_latency(self, latency_s: float) -> None:
        self.camera_latency.update(latency_s)

    @property
    def loop_delay_s(self) -> float | None:
        """Estimated capture-to-applied loop delay: camera latency plus half the RTT."""
        return _loop(self.camera_latency.srtt, self.rtt.srtt)

    def _loop_bound(self) -> float | None:
        """The same, from each estimator's conservative bound: what the gain is scheduled on."""
        return _loop(self.camera_latency.bound, self.rtt.bound)

    def on_seen(self, pose: Pose | None, t_capture: float) -> None:
        """Where a frame showed the UGV (None: it was not found, so nothing to check)."""
        if pose is None:
            self.check.forget()
        elif self.options.predict:
            self.check.seen(t_capture, pose)

    def prepare(self, pose: Pose, t_capture: float, now: float) -> Pose:
        if not self.options.predict:
            return pose
        delay = self.command_delay_s
        predicted = self.preprocessor.predict(pose, t_capture, now, delay)
        self.check.expect(now + delay, predicted)
        return predicted

    @property
    def prediction_error_cm(self) -> float | None:
        """The conservative error of the prediction checked so far (None: none yet)."""
        return self.check.error_cm

    @property
    def command_delay_s(self) -> float:
        """The command link's one-way delay: half the smoothed RTT.

        Until the first acknowledgement there is no RTT (one whole round trip, over a
        second at the longest delays, in which the UGV already moves). Taking the command
        link as slow as the camera link meanwhile is a guess, but a far better one than
        no delay at all, which would cut the prediction horizon short by a whole link.
        """
        if self.rtt.srtt is not None:
            return self.rtt.srtt / 2
        return self.camera_latency.srtt or 0.0

    def scale(self, twist: Twist, now: float) -> Twist:
        """``twist`` scaled by the scheduled gain, and recorded as sent at ``now``."""
        out = self.scaled(twist)
        self.preprocessor.record(now, out)
        return out

    def scaled(self, twist: Twist) -> Twist:
        """``twist`` scaled by the scheduled gain, not yet recorded as sent (the caller
        records what it does send: this, or a stop)."""
        bound = self._loop_bound()
        if self.options.schedule and bound is not None:
            self.gain = self.table.gain(bound, self.check.error_cm)
        else:
            self.gain = 1.0
        # Scaling may push past the wheel limits: saturate again, keeping the curvature.
        v, w = twist.linear_x * self.gain, twist.angular_z * self.gain
        return Twist(*saturate(v, w, self.limits))
