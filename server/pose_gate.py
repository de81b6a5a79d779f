"""The pose gate: a detection is believed only where the UGV could have driven to.

The camera is the UGV's only sensor, so whatever shows its marking is, to the
server, the UGV: a copy of its ArUco marker (or of the disc marking) held up
elsewhere would move the estimate there at once, and the server would steer by it.
The gate bounds each new detection by the last believed one: between the two
frames' capture times ``t0`` and ``t1`` the UGV can have covered at most

    reach = margin_m + speed_factor * integral over [t0, t1] of v(t) dt

where ``v(t)`` is the fastest linear speed among the commands that may be acting at
``t`` (capped at the drive's top speed), and the integral starts ``lag_s`` early,
since a frame may show the UGV as it was a little before its capture time (a camera
that stalled, then drew what it had). A command may act from when it is sent until
the first of: its age limit (the UGV refuses older ones) and its hold; once its
acknowledgement is back, its watchdog and the motors' run-down (``hold_s``) after
that; once a newer command's acknowledgement is back, the run-down after that (the
UGV never takes an older command after a newer one). So a UGV sent stop commands
that it acknowledged cannot be anywhere new however long it is refused, and one on a
slow link may still be driving by a command sent seconds ago. The heading is bounded
the same way by the commands' turn rates. Each detection is checked from the newest
pose believed and from the oldest of the last second (``anchor_s``), so that the
margin is paid once a second: a copy cannot creep away by it a frame at a time.

A detection outside that reach is refused and counted. A few refused in a row make
the UGV lost (:class:`PoseJumped`, its reason); it is found again by a detection
within reach of the last believed pose, or by an operator's new goal, which re-arms a
gate that refuses (:meth:`PoseGate.rearm`).

The Session owns the gate (it is about the UGV and the commands it was sent, and it
outlives a map); its Navigator asks it about each detection. Pure: no clock, no I/O.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass
from enum import StrEnum

import numpy as np
from pydantic import BaseModel, ConfigDict, Field

from server.errors import PoseJumped
from shared.drive import MAX_WHEEL_SPEED, TRACK_M

MAX_COMMANDS = 1024  # over a minute of commands at 15 frames a second


class GateMode(StrEnum):
    COMMANDS = "commands"  # bounded by the commands sent (the default)
    TOP_SPEED = "top_speed"  # bounded by the drive's top speed only
    OFF = "off"


class PoseGateParams(BaseModel):
    """How far a new detection may be from the last believed one."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    mode: GateMode = Field(
        GateMode.COMMANDS,
        description="commands: what the commands sent could drive; top_speed: what the "
        "drive could at full speed (a UGV not steered by this server, such as a video's); "
        "off: every detection is believed",
    )
    margin_m: float = Field(
        0.05, gt=0.0, description="the localisation's noise and a frame's jitter, in m"
    )
    heading_margin_rad: float = Field(0.35, gt=0.0, le=math.pi)
    speed_factor: float = Field(
        2.0,
        ge=1.0,
        description="true speed over commanded at most: a UGV whose wheels are larger "
        "than modelled, or that slips",
    )
    top_speed_m_s: float = Field(MAX_WHEEL_SPEED, gt=0.0)
    top_turn_rad_s: float = Field(2 * MAX_WHEEL_SPEED / TRACK_M, gt=0.0)
    max_age_s: float = Field(
        6.5, gt=0.0, description="the UGV's age limit on commands (ISPACE_UGV_MAX_AGE_S)"
    )
    rundown_s: float = Field(0.5, ge=0.0, description="the motors' run-down once replaced")
    hold_s: float = Field(
        1.0,
        ge=0.0,
        description="how long a command received moves the UGV with no newer one: its "
        "watchdog (0.5 s) and the run-down",
    )
    lag_s: float = Field(
        1.0,
        ge=0.0,
        description="how much older than its capture time a frame's view may be (a "
        "camera that stalled, then sent what it had): the commands acting this long "
        "before the reference count too",
    )
    anchor_s: float = Field(
        1.0,
        gt=0.0,
        description="a detection is checked from the newest pose believed and from the "
        "oldest of this long ago, so that the margin is paid once in this time",
    )
    refusals_to_lost: int = Field(
        3, ge=1, description="detections refused in a row that make the UGV lost"
    )


@dataclass(frozen=True, slots=True)
class Refusal:
    """A detection refused: why, and whether the UGV is now lost by it."""

    error: PoseJumped
    lost: bool


@dataclass(frozen=True, slots=True)
class _Believed:
    t: float
    x: float
    y: float
    theta: float


@dataclass(slots=True)
class _Sent:
    seq: int
    t: float  # when it was sent
    linear: float  # |m/s|
    angular: float  # |rad/s|
    end: float  # after this it moves the UGV no more


class PoseGate:
    """The last believed pose, the commands sent since, and what was refused."""

    def __init__(self, params: PoseGateParams | None = None) -> None:
        self.params = params or PoseGateParams()
        self._believed: _Believed | None = None
        self._history: deque[_Believed] = deque()  # believed in the last anchor_s
        self._commands: deque[_Sent] = deque()  # by seq, which grows with time
        self.refused = 0  # detections refused, in all
        self.in_a_row = 0

    @property
    def refusing(self) -> bool:
        """Whether the UGV is lost by refused detections."""
        return self.in_a_row >= self.params.refusals_to_lost

    def commanded(self, seq: int, t_sent: float, linear: float, angular: float) -> None:
        """Command ``seq`` went to the UGV at ``t_sent``: it may drive by it a while."""
        p = self.params
        self._commands.append(
            _Sent(seq, t_sent, abs(linear), abs(angular), t_sent + p.max_age_s + p.hold_s)
        )
        self._forget()

    def acknowledged(self, seq: int, t_ack: float) -> None:
        """The UGV's acknowledgement of ``seq`` arrived at ``t_ack``: the UGV had it by
        then, and will take no older command."""
        p = self.params
        for c in self._commands:
            if c.seq == seq:
                c.end = min(c.end, t_ack + p.hold_s)
            elif c.seq < seq:
                c.end = min(c.end, t_ack + p.rundown_s)
        self._forget()

    def rearm(self) -> None:
        """An operator's word that the UGV is wherever it is next seen (a new goal):
        a gate that refuses takes the next detection as it is."""
        if self.refusing:
            self._believed = None
            self._history.clear()
            self.in_a_row = 0

    def check(self, x: float, y: float, theta: float, t_capture: float) -> Refusal | None:
        """None, and the pose is believed; or why it is refused."""
        p = self.params
        last = self._believed
        if p.mode == GateMode.OFF or last is None:
            self._believe(x, y, theta, t_capture)
            return None
        # From the newest pose believed, and from the oldest of the last anchor_s: the
        # margin is paid once a second, so a copy cannot creep away by it frame by frame.
        for ref in (last, self._history[0]):
            t0, t1 = min(ref.t, t_capture), max(ref.t, t_capture)  # another camera's frame
            driven, turned_max = self._reach(t0, t1)
            reach = p.margin_m + driven
            jump = math.hypot(x - ref.x, y - ref.y)
            turn_reach = p.heading_margin_rad + turned_max
            turned = abs(math.remainder(theta - ref.theta, math.tau))
            if jump > reach or turned > turn_reach:
                break
        else:
            if t_capture >= last.t:
                self._believe(x, y, theta, t_capture)
            else:
                self.in_a_row = 0
            return None
        self.refused += 1
        self.in_a_row += 1
        dt = t1 - t0
        if jump > reach:
            what = (
                f"{jump:.2f} m from where it was {dt:.2f} s before, where it could have "
                f"driven {reach:.2f} m at most"
            )
        else:
            what = (
                f"turned {math.degrees(turned):.0f} degrees in {dt:.2f} s, where it could "
                f"have turned {math.degrees(turn_reach):.0f} at most"
            )
        lost = self.refusing
        tail = (
            "; the UGV is held still until it is seen within reach again, or a new goal "
            "is set (a copy of its marking in view?)"
            if lost
            else ""
        )
        return Refusal(
            PoseJumped(
                f"the camera shows the UGV {what}: {self.in_a_row} detection(s) in a row "
                f"refused{tail}"
            ),
            lost,
        )

    def _believe(self, x: float, y: float, theta: float, t: float) -> None:
        self._believed = _Believed(t, x, y, theta)
        self._history.append(self._believed)
        while self._history[0].t < t - self.params.anchor_s:
            self._history.popleft()
        self.in_a_row = 0
        self._forget()

    def _forget(self) -> None:
        """Drop the commands that can move the UGV no more after the last believed
        frame; past MAX_COMMANDS (a link with no acknowledgements for a minute), fold
        the two oldest into one as loose as both."""
        if self._history:
            since = self._history[0].t - self.params.lag_s
            self._commands = deque(c for c in self._commands if c.end >= since)
        while len(self._commands) > MAX_COMMANDS:
            a, b = self._commands.popleft(), self._commands.popleft()
            merged = _Sent(b.seq, a.t, max(a.linear, b.linear), max(a.angular, b.angular), 0.0)
            merged.end = max(a.end, b.end)
            self._commands.appendleft(merged)

    def _reach(self, t0: float, t1: float) -> tuple[float, float]:
        """How far the UGV can have driven, and turned, between ``t0`` and ``t1``."""
        p = self.params
        if p.mode == GateMode.TOP_SPEED:
            dt = t1 - t0
            return p.speed_factor * p.top_speed_m_s * dt, p.speed_factor * p.top_turn_rad_s * dt
        t0 -= p.lag_s
        cmds = [c for c in self._commands if c.t < t1 and c.end > t0]
        if not cmds:
            return 0.0, 0.0
        starts = np.array([c.t for c in cmds])
        ends = np.array([c.end for c in cmds])
        speeds = np.array(
            [[min(c.linear, p.top_speed_m_s), min(c.angular, p.top_turn_rad_s)] for c in cmds]
        )
        cuts = np.unique(np.clip(np.concatenate(([t0, t1], starts, ends)), t0, t1))
        lo, hi = cuts[:-1], cuts[1:]
        # Between two cuts the same commands act throughout: the fastest of them.
        acting = (starts[None, :] <= lo[:, None]) & (ends[None, :] >= hi[:, None])
        fastest = np.where(acting[:, :, None], speeds[None, :, :], 0.0).max(axis=1)
        driven, turned = p.speed_factor * ((hi - lo) @ fastest)
        return float(driven), float(turned)
