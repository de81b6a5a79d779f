"""Command intake of the UGV: which velocity command to execute right now.

Sans-I/O: the WebSocket client (or the harness) feeds it commands with their arrival
time, tells it when each acknowledgement left, and asks it, at any time, for the twist
to execute. It keeps the newest valid command, rejects older or stale ones, and its
watchdog returns a stop once no valid command has come for ``cmd_timeout_s``.

**A command's age** is measured on a clock the UGV and the server agree on. Each
command echoes the newest acknowledgement the server has had (``ack_seq`` and its
arrival ``t_ack_recv`` on the server's clock); with the command's send time, its
arrival here and the acknowledgement's departure, that is one NTP exchange, which
:class:`shared.clock.ClockSync` turns into the server's clock offset. No two-way
exchange can tell a slow command link from a clock offset (all of a round trip may
be on the way here), so the age the intake judges by is a *bound*: the estimate plus
its uncertainty (half the largest round trip the estimate trusted: the truth is
always within it). Under a sustained delay that bound is steady, so a command refused
as too old is never accepted later while the delay lasts, and a command older than
``max_age_s`` is always refused. Until the first exchange is
complete, a command's age cannot be told, and with ``max_age_s`` set it is refused
(``unsynced``): the UGV moves only on commands it knows to be fresh.
"""

from __future__ import annotations

from collections import OrderedDict
from dataclasses import dataclass

from pydantic import BaseModel, ConfigDict, Field

from shared.clock import ClockSync
from shared.wire import AckMsg, CommandMsg, Verdict

# Commands whose acknowledgement may still be echoed back: an echo comes a round trip
# and a frame after the command, over 5 s on the slowest designed command link.
EXCHANGES_KEPT = 256
# The absolute limit on a command's age. The system is designed for loop delays up to
# 2.5 s (the delay-curve experiment's largest), all of which may be on the command
# link, commands and acknowledgements alike. The intake's age bound is the link's round
# trip, twice that: 5 s, plus 1.5 s for jitter (the curve's 10 % of the delay is 0.35 s
# on that round trip; 5.5 s, tried first, stopped the UGV there) and scheduling.
# Anything slower leaves the UGV stopped (the server reports link_too_slow). Stale
# commands are still refused at once: an exchange's round trip bounds their age as
# tightly as it bounds a fresh one's.
MAX_COMMAND_AGE_S = 6.5


class IntakeParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    cmd_timeout_s: float = Field(0.5, gt=0.0)
    max_age_s: float | None = Field(
        MAX_COMMAND_AGE_S,
        gt=0.0,
        description="refuse commands that may be older than this (s); None: no limit",
    )


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    seq: int
    t_sent: float  # on the sender's clock
    linear_x: float
    angular_z: float
    ack_seq: int | None = None  # the newest acknowledgement the sender has had ...
    t_ack_recv: float | None = None  # ... and when it arrived, on the sender's clock


@dataclass(slots=True)
class _Exchange:
    t_sent: float  # the server's clock
    t_recv: float  # ours
    t_ack: float | None = None  # ours: when the acknowledgement left


class CommandIntake:
    def __init__(self, params: IntakeParams | None = None) -> None:
        self.params = params or IntakeParams()
        self.current: VelocityCommand | None = None
        self._accepted_at = float("-inf")
        # Our clock minus the server's, from the exchanges the commands complete.
        self.clock = ClockSync()
        self._exchanges: OrderedDict[int, _Exchange] = OrderedDict()
        self.last_age_s: float | None = None  # the bound on the newest command's age

    def offer(self, cmd: VelocityCommand, now: float) -> Verdict:
        """Judge a command that arrived at ``now``; execute it if accepted."""
        self._complete_exchange(cmd)
        self._exchanges[cmd.seq] = _Exchange(cmd.t_sent, now)
        while len(self._exchanges) > EXCHANGES_KEPT:
            self._exchanges.popitem(last=False)
        self.last_age_s = self.age_bound_s(cmd, now)
        if self.current is not None and cmd.seq <= self.current.seq:
            return Verdict.OUT_OF_ORDER
        if self.params.max_age_s is not None:
            if self.last_age_s is None:
                return Verdict.UNSYNCED
            if self.last_age_s > self.params.max_age_s:
                return Verdict.STALE
        self.current = cmd
        self._accepted_at = now
        return Verdict.ACCEPTED

    def take(
        self, cmd: CommandMsg, now: float, true_pose: tuple[float, float, float] | None = None
    ) -> AckMsg:
        """Judge a command from the wire that arrived at ``now`` and acknowledge it at
        once: the acknowledgement to send back, with the (simulated) true pose."""
        verdict = self.offer(
            VelocityCommand(
                cmd.seq, cmd.t_sent, cmd.linear_x, cmd.angular_z, cmd.ack_seq, cmd.t_ack_recv
            ),
            now,
        )
        self.acknowledged(cmd.seq, now)
        age = self.last_age_s
        x, y, theta = true_pose if true_pose is not None else (None, None, None)
        return AckMsg(
            seq=cmd.seq,
            t_recv=now,
            t_apply=now,
            accepted=verdict == Verdict.ACCEPTED,
            verdict=verdict,
            age_s=None if age is None else max(-1e6, min(1e6, age)),
            true_x=x,
            true_y=y,
            true_theta=theta,
        )

    def acknowledged(self, seq: int, t_ack: float) -> None:
        """The acknowledgement of command ``seq`` left at ``t_ack`` (our clock)."""
        exchange = self._exchanges.get(seq)
        if exchange is not None:
            exchange.t_ack = t_ack

    def age_bound_s(self, cmd: VelocityCommand, now: float) -> float | None:
        """How old ``cmd``, arrived at ``now``, may be: None before the first exchange."""
        offset, unsure = self.clock.offset_s, self.clock.uncertainty_s
        if offset is None or unsure is None:
            return None
        return now - (cmd.t_sent + offset) + unsure

    def _complete_exchange(self, cmd: VelocityCommand) -> None:
        if cmd.ack_seq is None or cmd.t_ack_recv is None:
            return
        exchange = self._exchanges.get(cmd.ack_seq)
        if exchange is None or exchange.t_ack is None:
            return
        self.clock.add(exchange.t_sent, exchange.t_recv, exchange.t_ack, cmd.t_ack_recv)
        exchange.t_ack = None  # each exchange counts once, however often it is echoed

    def halt(self) -> None:
        """Stop now: the link is known to be gone (closed), no need to wait for the
        watchdog. Only a newer command moves the UGV again."""
        self._accepted_at = float("-inf")

    def twist(self, now: float) -> tuple[float, float]:
        """The (linear, angular) command to execute at ``now``; (0, 0) once timed out."""
        if self.current is None or now - self._accepted_at > self.params.cmd_timeout_s:
            return 0.0, 0.0
        return self.current.linear_x, self.current.angular_z

    def expires_at(self) -> float:
        """When the watchdog will stop the UGV if nothing new arrives."""
        return self._accepted_at + self.params.cmd_timeout_s
