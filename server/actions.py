"""What a Session hands its shell: the actions to carry out (send a command, store a
sample, close a run) and the records they carry (the run store's rows)."""

from __future__ import annotations

import math
from dataclasses import dataclass, fields
from typing import Any

import numpy as np
import numpy.typing as npt

from shared.wire import CommandMsg


@dataclass(slots=True)
class SampleRecord:
    """One control step of a run: what the server estimated and sent, and (from the
    command's acknowledgement) what truly happened. The run store's row."""

    run_id: int
    t: float  # when the command was sent
    seq: int
    t_capture: float  # of the frame it answers (for the loop delay, not stored)
    est_x: float | None
    est_y: float | None
    est_theta: float | None
    linear_x: float
    angular_z: float
    gain: float
    state: str
    camera_latency_s: float | None
    processing_s: float | None = None  # frame received to command sent (the shell's)
    loop_delay_s: float | None = None
    rtt_s: float | None = None
    true_x: float | None = None
    true_y: float | None = None
    true_theta: float | None = None
    # Where the controller steered for this step (None unless it was navigating).
    ref_x: float | None = None
    ref_y: float | None = None

    def as_dict(self) -> dict[str, Any]:
        return {f.name: getattr(self, f.name) for f in fields(self)}


@dataclass
class ClosingRun:
    """A run that has ended but whose last commands are still in flight: their samples
    wait for their acknowledgements (the true pose) until ``deadline``."""

    run_id: int
    state: str
    reference: npt.NDArray[np.float64] | None
    final: dict[str, Any]
    deadline: float
    retry_at: float = -math.inf  # after the store failed to take it


@dataclass(frozen=True)
class Send:
    """Send this command to the UGV."""

    msg: CommandMsg


@dataclass(frozen=True)
class StoreSample:
    """Store this control step of a run."""

    sample: SampleRecord


@dataclass(frozen=True)
class CloseRun:
    """Store these last samples of an ended run, then its end state and metrics; then
    say :meth:`Session.run_closed` (or :meth:`Session.retry_later`)."""

    run: ClosingRun
    samples: list[SampleRecord]


Action = Send | StoreSample | CloseRun
