"""The virtual-time harness: the whole loop of the paper's Fig. 9, on a virtual clock.

The same cores the networked processes use, wired through an event queue instead of
sockets (h11's ConnectionPair, grown up)::

    camera tick --(camera link delay)--> Navigator.on_frame --(command link delay)-->
    UGV command intake --> differential-drive physics --> true pose --> camera tick

Each link is a netem-shaped delay on an ordered byte stream. Physics runs in 10 ms
steps between events. Nothing here reads a wall clock except to report ``wall_s``, so a
run is deterministic for its seed and runs much faster than real time.
"""

from __future__ import annotations

import heapq
import math
import time
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from camera_sim.camera import Camera, CameraParams
from camera_sim.scenes import Pose, Scene, clearance_map
from server.control.gsm import DriveModel, GainSchedule, GainScheduler, GsmOptions
from server.control.quadratic import Controller, QuadraticCurveController, QuadraticParams
from server.navigator import Navigator, NavigatorParams, NavState, PlannerFactory
from server.planning.hpf import HarmonicPlanner
from server.planning.path_error import distance_to_path
from server.vision.images import decode_image
from shared.delay import DelayModel, DelaySpec, Distribution, OrderedLink
from ugv_client.intake import CommandIntake, IntakeParams, VelocityCommand
from ugv_client.kinematics import DiffDrive, UGVParams

PHYSICS_STEP_S = 0.01


@dataclass(frozen=True)
class RunConfig:
    """One simulated run. ``delay_s`` is the total added loop delay, split evenly
    between the camera link and the command link (DESIGN.md section 1)."""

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


@dataclass
class Sample:
    """One control step, as the server saw it and as it truly was."""

    t: float
    true_pose: Pose
    estimate: Pose | None
    linear_x: float
    angular_z: float
    steps: int
    distance_error_m: float | None
    state: str
    gain: float = 1.0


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

    def summary(self) -> dict[str, Any]:
        return {
            "arrived": self.arrived,
            "collided": self.collided,
            "time_s": round(self.time_s, 3),
            "path_length_m": round(self.path_length_m, 4),
            "distance_error_cm": {k: round(v, 3) for k, v in self.distance_error_cm.items()},
            "min_clearance_cm": round(self.min_clearance_cm, 2),
            "final_state": self.final_state,
            "wall_s": round(self.wall_s, 3),
            "error": self.error,
        }


class Kind(IntEnum):
    # Order breaks ties at equal times: commands land before the next frame is taken.
    COMMAND = 0
    ACK = 1
    FRAME = 2
    CAMERA = 3


class Clearance:
    """Distance from the UGV's body to the true obstacles (negative: collision)."""

    def __init__(self, scene: Scene, radius_m: float, scale: int = 4) -> None:
        self.dist, self.pixel_m = clearance_map(scene, scale)
        self.radius_m = radius_m
        self.height_m = scene.geometry.height * scene.geometry.resolution_m

    def __call__(self, x: float, y: float) -> float:
        r = int((self.height_m - y) / self.pixel_m)
        c = int(x / self.pixel_m)
        if not (0 <= r < self.dist.shape[0] and 0 <= c < self.dist.shape[1]):
            return -self.radius_m
        return float(self.dist[r, c]) - self.radius_m


def drive_model(ugv: UGVParams) -> DriveModel:
    """The predictor's model of this UGV's drive: its nominal parameters, as a server
    would be configured with them; never its state or its noise."""
    return DriveModel.of(ugv)


def run(config: RunConfig, controller: Controller | None = None) -> RunResult:
    """Simulate one run to arrival, collision, an unreachable verdict or the time limit.

    ``controller`` replaces the one ``config.controller`` describes (to instrument it).
    """
    wall0 = time.perf_counter()
    scene = config.scene
    start = config.start or scene.start
    goal = config.goal_xy or scene.goal_xy
    half = DelaySpec(
        delay_s=config.delay_s / 2,
        jitter_s=config.jitter_s / 2,
        correlation=config.correlation,
        distribution=config.distribution,
    )
    camera_link = OrderedLink(DelayModel(half, config.seed * 7 + 1))
    command_link = OrderedLink(DelayModel(half, config.seed * 7 + 2))
    ack_link = OrderedLink(DelayModel(half, config.seed * 7 + 3))  # the same link, back
    camera = Camera(scene, config.camera, seed=config.seed)
    body = DiffDrive(start, config.ugv, seed=config.seed)
    intake = CommandIntake(config.intake)
    limits = config.controller.for_drive(config.ugv)  # the controller saturates to the UGV
    navigator = Navigator(
        scene.geometry,
        controller or QuadraticCurveController(limits),
        NavigatorParams(make_planner=config.make_planner),
        gsm=GainScheduler(
            config.gsm_schedule, config.gsm, limits, drive_model(config.ugv)
        )
        if config.gsm is not None
        else None,
    )
    sent_at: dict[int, float] = {}
    navigator.set_goal(goal)
    clearance = Clearance(scene, config.ugv.radius_m)

    queue: list[tuple[float, int, int, Any]] = []
    counter = 0

    def push(t: float, kind: Kind, payload: Any) -> None:
        nonlocal counter
        counter += 1
        heapq.heappush(queue, (t, int(kind), counter, payload))

    push(0.0, Kind.CAMERA, 0)
    t_phys = 0.0
    path_length = 0.0
    min_clear = clearance(start[0], start[1])
    collided = min_clear < 0
    trajectory = [(start[0], start[1])]
    samples: list[Sample] = []
    reference: npt.NDArray[np.float64] | None = None
    end_time: float | None = None
    unreachable_since: float | None = None
    frame_period = 1.0 / config.camera.fps

    def advance_to(t_end: float) -> None:
        nonlocal t_phys, path_length, min_clear, collided
        while t_phys < t_end - 1e-12 and not collided:
            step_end = min(t_end, t_phys + PHYSICS_STEP_S)
            expiry = intake.expires_at()
            if t_phys < expiry < step_end:
                step_end = expiry  # the watchdog stops the UGV mid-step
            v, w = intake.twist(t_phys)
            x0, y0 = body.state.x, body.state.y
            body.advance(step_end - t_phys, v, w)
            t_phys = step_end
            x1, y1 = body.state.x, body.state.y
            path_length += math.hypot(x1 - x0, y1 - y0)
            trajectory.append((x1, y1))
            c = clearance(x1, y1)
            min_clear = min(min_clear, c)
            if c < 0:
                collided = True

    while queue:
        t, kind, _, payload = heapq.heappop(queue)
        if t > config.max_time_s:
            break
        advance_to(t)
        if collided:
            end_time = t_phys
            break
        if kind == Kind.CAMERA:
            seq = payload
            push(camera_link.arrival(t), Kind.FRAME, (seq, t, camera.jpeg(body.state.pose)))
            push(t + frame_period, Kind.CAMERA, seq + 1)
        elif kind == Kind.FRAME:
            seq, t_capture, jpeg = payload
            command = navigator.on_frame(decode_image(jpeg), seq, t_capture, now=t)
            if command is None:
                continue  # the GSM dropped a stale frame: nothing is sent
            job = navigator.next_job()
            if job is not None:
                navigator.plan_finished(job.run())
                if navigator.plan is not None:
                    reference = navigator.plan.reference_path()
            error = None
            if reference is not None and navigator.state == NavState.NAVIGATING:
                error = distance_to_path((body.state.x, body.state.y), reference)
            est = navigator.pose
            out = navigator.last_output
            samples.append(
                Sample(
                    t,
                    body.state.pose,
                    (est.x, est.y, est.theta) if est is not None else None,
                    command.linear_x,
                    command.angular_z,
                    out.steps if out is not None else 0,
                    error,
                    navigator.state.value,
                    command.gain,
                )
            )
            sent_at[command.seq] = t
            push(
                command_link.arrival(t),
                Kind.COMMAND,
                VelocityCommand(command.seq, t, command.linear_x, command.angular_z),
            )
            if navigator.state == NavState.ARRIVED:
                end_time = t
                break
            if navigator.state == NavState.UNREACHABLE:
                unreachable_since = unreachable_since if unreachable_since is not None else t
                if t - unreachable_since >= config.settle_s:
                    end_time = t
                    break
            if navigator.state == NavState.IDLE and navigator.last_error is not None:
                end_time = t
                break
        elif kind == Kind.COMMAND:
            intake.offer(payload, t)
            push(ack_link.arrival(t), Kind.ACK, payload.seq)
        else:
            t_sent = sent_at.pop(payload, None)
            if t_sent is not None and navigator.gsm is not None:
                navigator.gsm.on_rtt(t - t_sent)

    errors = [s.distance_error_m for s in samples if s.distance_error_m is not None]
    stats = (
        {
            "mean": 100 * float(np.mean(errors)),
            "median": 100 * float(np.median(errors)),
            "max": 100 * float(np.max(errors)),
        }
        if errors
        else {"mean": 0.0, "median": 0.0, "max": 0.0}
    )
    state = navigator.state
    error_text = str(navigator.last_error) if navigator.last_error is not None else None
    if state == NavState.UGV_LOST or (state not in (NavState.IDLE, NavState.UNREACHABLE)):
        error_text = error_text if state == NavState.UGV_LOST else None
    return RunResult(
        arrived=state == NavState.ARRIVED,
        collided=collided,
        time_s=end_time if end_time is not None else min(t_phys, config.max_time_s),
        path_length_m=path_length,
        distance_error_cm=stats,
        min_clearance_cm=100 * min_clear,
        final_state="collided" if collided else state.value,
        wall_s=time.perf_counter() - wall0,
        error=error_text,
        reference_path=reference if reference is not None else np.zeros((0, 2)),
        trajectory=np.array(trajectory),
        samples=samples,
    )
