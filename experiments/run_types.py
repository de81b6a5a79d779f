"""What a simulated run is given and what it gives back: the run's settings
(:class:`RunConfig`), its UGVs (:class:`UGVEntry`), and the outcome of one UGV
(:class:`RunResult`) or of a fleet (:class:`FleetResult`)."""

from __future__ import annotations

import math
from dataclasses import dataclass, field
from typing import Any

import numpy as np
import numpy.typing as npt

from camera_sim.camera import CameraParams
from camera_sim.perspective import Perspective
from camera_sim.scenes import Pose, Scene
from experiments.choices import LINK_CASES as LINK_CASES
from experiments.choices import LinkCase as LinkCase
from experiments.scoring import Sample
from server.actions import SampleRecord
from server.control.gsm import GainSchedule, GsmOptions
from server.control.quadratic import QuadraticParams
from server.nav_states import NavigatorParams, PlannerFactory
from server.planning.hpf import HarmonicPlanner
from server.pose_gate import GateMode
from shared.delay import DelaySpec, Distribution
from shared.scenario import Scenario
from ugv_client.intake import IntakeParams
from ugv_client.kinematics import UGVParams


@dataclass(frozen=True)
class RunConfig:
    """One simulated run. ``delay_s`` is the total added loop delay, split evenly
    between the camera link and the command link (DESIGN.md section 1) unless ``link``
    puts all of it on one: ``"camera"`` (frames late, commands instant) or ``"command"``
    (commands late, and their acknowledgements as late, as netem on that link delays
    both ways). Jitter goes with the delay."""

    scene: Scene
    start: Pose | None = None
    goal_xy: tuple[float, float] | None = None
    delay_s: float = 0.1
    jitter_s: float = 0.0
    correlation: float = 0.0
    distribution: Distribution = "normal"
    controller: QuadraticParams = field(default_factory=QuadraticParams)
    camera: CameraParams = field(default_factory=CameraParams)
    ugv: UGVParams = field(default_factory=UGVParams)
    intake: IntakeParams = field(default_factory=IntakeParams)
    make_planner: PlannerFactory = HarmonicPlanner
    gsm: GsmOptions | None = None  # None: no Gain Scheduler Middleware
    gsm_schedule: GainSchedule | None = None  # None: the packaged table
    seed: int = 0
    max_time_s: float = 120.0
    settle_s: float = 3.0  # how long to watch a UGV that was told its goal is unreachable
    # Obstacles from every frame, as the server sees them by default; False: the map of
    # the empty workspace alone (the paper's frozen world, the moving experiment's baseline).
    live: bool = True
    blocked_wait_s: float = NavigatorParams.model_fields["blocked_wait_s"].default
    # Which detections are believed (server.pose_gate), as ISPACE_SERVER_POSE_GATE says.
    pose_gate: GateMode = GateMode.COMMANDS
    # A camera that sees the workspace in perspective (a tilted mount) instead of from
    # straight above: each frame is seen through it and rectified with its calibration,
    # as ``ispace camera --source ... --calibration`` does with a real camera.
    mount: Perspective | None = None
    link: LinkCase = "split"
    # How long each frame's live-world job (its re-solve) takes on the virtual clock: 0,
    # within its frame; more, its result lands that much later and the next frame's job
    # waits for it, as the server's worker thread does on a busy machine.
    world_lag_s: float = 0.0
    # Whether a command that would drive into another UGV is held (server.fleet.closing_in).
    peer_guard: bool = NavigatorParams.model_fields["peer_guard"].default

    def link_delays(self) -> tuple[DelaySpec, DelaySpec]:
        """The camera link's and the command link's one-way delay (each way)."""
        camera = {"split": 0.5, "camera": 1.0, "command": 0.0}[self.link]
        specs = tuple(
            DelaySpec(
                delay_s=self.delay_s * share,
                jitter_s=self.jitter_s * share,
                correlation=self.correlation,
                distribution=self.distribution,
            )
            for share in (camera, 1.0 - camera)
        )
        return specs[0], specs[1]


@dataclass
class RunResult:
    arrived: bool
    collided: bool
    time_s: float
    path_length_m: float
    distance_error_cm: dict[str, float]
    min_clearance_cm: float
    final_state: str
    wall_s: float
    error: str | None
    reference_path: npt.NDArray[np.float64]
    trajectory: npt.NDArray[np.float64]
    samples: list[Sample]
    # The run as the server's session recorded it (truth from the acknowledgements).
    records: list[SampleRecord] = field(default_factory=list)
    struck: bool = False  # a mover ran into the UGV while it stood or drew away
    replans: int = 0
    replan_ms: list[float] = field(default_factory=list)
    blocked_s: float = 0.0
    # The GSM's check of its pose prediction against the poses later seen (cm; None
    # without prediction): the mean and the worst of the errors it measured.
    prediction_cm: dict[str, float] | None = None

    def summary(self) -> dict[str, Any]:
        ms = sorted(self.replan_ms)
        return {
            "arrived": self.arrived,
            "collided": self.collided,
            "struck": self.struck,
            "replans": self.replans,
            "replan_ms": {
                "p50": round(ms[len(ms) // 2], 3) if ms else None,
                "p95": round(ms[min(len(ms) - 1, int(0.95 * len(ms)))], 3) if ms else None,
                "max": round(ms[-1], 3) if ms else None,
            },
            "blocked_s": round(self.blocked_s, 3),
            "time_s": round(self.time_s, 3),
            "path_length_m": round(self.path_length_m, 4),
            "distance_error_cm": {k: round(v, 3) for k, v in self.distance_error_cm.items()},
            "min_clearance_cm": round(self.min_clearance_cm, 2),
            "final_state": self.final_state,
            "wall_s": round(self.wall_s, 3),
            "error": self.error,
            "prediction_error_cm": self.prediction_cm,
        }


@dataclass(frozen=True)
class UGVEntry:
    """One UGV of a simulation: where it starts, its goal, and the marker on its top
    (None: the disc marking, which only a lone UGV may carry)."""

    ugv_id: str
    start: Pose
    goal_xy: tuple[float, float]
    marker: int | None = None


def markers_of(spec: Scenario) -> list[int | None]:
    """Each UGV's marker: its entry's ``marker``, else its place in the list (a single
    UGV with no marker given carries the disc marking, as the paper's did)."""
    out: list[int | None] = []
    for k, entry in enumerate(spec.ugvs):
        given = entry.marker
        out.append(given if given is not None else (k if len(spec.ugvs) > 1 else None))
    return out


def entries_of(spec: Scenario) -> list[UGVEntry]:
    return [
        UGVEntry(
            u.id, (u.start[0], u.start[1], math.radians(u.start[2])), (u.goal[0], u.goal[1]), m
        )
        for u, m in zip(spec.ugvs, markers_of(spec), strict=True)
    ]


@dataclass
class FleetResult:
    """A run of several UGVs: each one's :class:`RunResult`, and their contacts."""

    ugvs: dict[str, RunResult]
    ugv_collisions: int
    contacts: list[tuple[float, str, str]]  # (t, id, id) of each UGV-UGV contact
    yielding_s: dict[str, float]
    wall_s: float

    @property
    def arrived(self) -> bool:
        return all(r.arrived for r in self.ugvs.values())

    @property
    def collided(self) -> bool:
        return any(r.collided for r in self.ugvs.values())

    def summary(self) -> dict[str, Any]:
        return {
            "arrived": self.arrived,
            "collided": self.collided,
            "ugv_collisions": self.ugv_collisions,
            "time_s": round(max((r.time_s for r in self.ugvs.values()), default=0.0), 3),
            "wall_s": round(self.wall_s, 3),
            "ugvs": {
                k: {**r.summary(), "yielding_s": round(self.yielding_s[k], 3)}
                for k, r in self.ugvs.items()
            },
        }
