"""Command intake of the UGV: which velocity command to execute right now.

Sans-I/O: the WebSocket client (or the harness) feeds it commands with their arrival
time and asks it, at any time, for the twist to execute. It keeps the newest valid
command, rejects older or stale ones, and its watchdog returns a stop once no valid
command has come for ``cmd_timeout_s``.
"""

from __future__ import annotations

from dataclasses import dataclass
from enum import StrEnum

from pydantic import BaseModel, ConfigDict, Field


class IntakeParams(BaseModel):
    model_config = ConfigDict(frozen=True, extra="forbid")

    cmd_timeout_s: float = Field(0.5, gt=0.0)
    max_age_s: float | None = Field(None, gt=0.0, description="reject commands older than this")


class Verdict(StrEnum):
    ACCEPTED = "accepted"
    OUT_OF_ORDER = "out_of_order"
    STALE = "stale"


@dataclass(frozen=True, slots=True)
class VelocityCommand:
    seq: int
    t_sent: float  # on the sender's clock
    linear_x: float
    angular_z: float


class CommandIntake:
    def __init__(self, params: IntakeParams | None = None) -> None:
        self.params = params or IntakeParams()
        self.current: VelocityCommand | None = None
        self._accepted_at = float("-inf")
        self.clock_offset_s = 0.0  # sender clock minus ours, estimated over the link

    def offer(self, cmd: VelocityCommand, now: float) -> Verdict:
        if self.current is not None and cmd.seq <= self.current.seq:
            return Verdict.OUT_OF_ORDER
        age = now - (cmd.t_sent - self.clock_offset_s)
        if self.params.max_age_s is not None and age > self.params.max_age_s:
            return Verdict.STALE
        self.current = cmd
        self._accepted_at = now
        return Verdict.ACCEPTED

    def twist(self, now: float) -> tuple[float, float]:
        """The (linear, angular) command to execute at ``now``; (0, 0) once timed out."""
        if self.current is None or now - self._accepted_at > self.params.cmd_timeout_s:
            return 0.0, 0.0
        return self.current.linear_x, self.current.angular_z

    def expires_at(self) -> float:
        """When the watchdog will stop the UGV if nothing new arrives."""
        return self._accepted_at + self.params.cmd_timeout_s
