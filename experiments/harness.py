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
from collections.abc import Callable
from dataclasses import dataclass, field
from enum import IntEnum
from typing import Any, Literal

import numpy as np
import numpy.typing as npt

from camera_sim.camera import Camera, CameraParams
from camera_sim.perspective import Perspective
from camera_sim.scenes import Pose, Scene, clearance_map, distance_to
from server.control.gsm import DriveModel, GainSchedule, GainScheduler, GsmOptions
from server.control.quadratic import Controller, QuadraticCurveController, QuadraticParams
from server.maps import image_map
from server.navigator import Navigator, NavigatorParams, NavState, PlannerFactory, WorldResult
from server.planning.hpf import HarmonicPlanner
from server.planning.path_error import distance_to_path
from server.session import SampleRecord, Session
from shared.delay import DelayModel, DelaySpec, Distribution, OrderedLink
from shared.images import decode_image
from shared.wire import AckMsg, CommandMsg
from ugv_client.intake import CommandIntake, IntakeParams
from ugv_client.kinematics import DiffDrive, UGVParams

PHYSICS_STEP_S = 0.01
LinkCase = Literal["split", "camera", "command"]
LINK_CASES: tuple[LinkCase, ...] = ("split", "camera", "command")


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


class Kind(IntEnum):
    # Order breaks ties at equal times: the goal is set before the frame it is set at,
    # and commands land before the next frame is taken.
    GOAL = -1
    COMMAND = 0
    ACK = 1
    WORLD = 2  # a live-world job's result (see RunConfig.world_lag_s)
    FRAME = 3
    CAMERA = 4


class Clearance:
    """Distance from the UGV's body to the true static obstacles (negative: collision)."""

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


@dataclass
class Contacts:
    """The UGV's contacts with the movers' true geometry, judged as each begins.

    A contact is the UGV's fault (``collided``) when, as it begins, the UGV's velocity
    has a component toward the mover; otherwise the mover ran into a UGV that stood or
    drew away (``struck``). A contact that goes on is judged once.
    """

    scene: Scene
    radius_m: float
    touching: set[int] = field(default_factory=set)
    collided: bool = False
    struck: bool = False

    def clearance(self, t: float, x: float, y: float, vx: float, vy: float) -> float:
        """The least clearance to a mover at time ``t``, judging contacts that begin."""
        least = math.inf
        for k, shape in enumerate(self.scene.movers_at(t)):
            d, nx, ny = distance_to(shape, x, y)
            gap = d - self.radius_m
            least = min(least, gap)
            if gap >= 0:
                self.touching.discard(k)
            elif k not in self.touching:
                self.touching.add(k)
                if vx * nx + vy * ny > 1e-3:  # moving toward it, faster than 1 mm/s
                    self.collided = True
                else:
                    self.struck = True
        return least


def step_sample(
    t: float,
    navigator: Navigator,
    body: DiffDrive,
    command: CommandMsg,
    reference: npt.NDArray[np.float64] | None,
) -> Sample:
    """The simulation's own record of a control step: the truth at the frame (which
    only a simulation knows), beside what the server estimated and sent."""
    error = None
    if reference is not None and navigator.state == NavState.NAVIGATING:
        error = distance_to_path((body.state.x, body.state.y), reference)
    est, out = navigator.pose, navigator.last_output
    return Sample(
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


def error_stats(samples: list[Sample]) -> dict[str, float]:
    """The paper's distance error over a run's samples: mean, median and max, in cm."""
    errors = [s.distance_error_m for s in samples if s.distance_error_m is not None]
    if not errors:
        return {"mean": 0.0, "median": 0.0, "max": 0.0}
    return {
        "mean": 100 * float(np.mean(errors)),
        "median": 100 * float(np.median(errors)),
        "max": 100 * float(np.max(errors)),
    }


def drive_model(ugv: UGVParams) -> DriveModel:
    """The predictor's model of this UGV's drive: its nominal parameters, as a server
    would be configured with them; never its state or its noise."""
    return DriveModel.of(ugv)


def warmup_frames(config: RunConfig) -> int:
    """Idle frames before the goal, as a deployed UGV is connected well before one is
    set: long enough for the UGV's clock sync (``ugv_client.intake``) to complete its
    first exchange, without which it refuses every command as unsynced. That takes a
    frame up the camera link, its command down, the acknowledgement back and the next
    command (echoing it) down again: the camera link once and the command link three
    times, their jitter, and a few frames. (A shorter warm-up once left every run above
    ~1 s of delay starting on commands the UGV refused while the predictor assumed them
    executed.)"""
    camera, command = config.link_delays()
    loop_s = camera.delay_s + 3 * command.delay_s + 4 * config.jitter_s
    return math.ceil(loop_s * config.camera.fps) + 3


def prediction_stats(navigator: Navigator) -> dict[str, float] | None:
    """How far the GSM's pose predictions were from the poses later seen (cm)."""
    gsm = navigator.gsm
    if gsm is None or not gsm.options.predict or gsm.check.checked == 0:
        return None
    check = gsm.check
    return {"mean": round(check.total_cm / check.checked, 3), "max": round(check.worst_cm, 3)}


def run(config: RunConfig, controller: Controller | None = None) -> RunResult:
    """Simulate one run to arrival, collision, an unreachable verdict or the time limit.

    ``controller`` replaces the one ``config.controller`` describes (to instrument it).
    """
    return Simulation(config, controller).run()


def navigator_for(config: RunConfig, controller: Controller | None = None) -> Navigator:
    """The Navigator a server would run for this UGV: its controller saturated to the
    UGV's drive, and the GSM predicting that drive."""
    limits = config.controller.for_drive(config.ugv)
    gsm = None
    if config.gsm is not None:
        gsm = GainScheduler(config.gsm_schedule, config.gsm, limits, drive_model(config.ugv))
    params = NavigatorParams(
        make_planner=config.make_planner,
        blocked_wait_s=config.blocked_wait_s,
        peer_guard=config.peer_guard,
    )
    if not config.live:
        params = params.model_copy(update={"live": None})
    return Navigator(
        config.scene.geometry, controller or QuadraticCurveController(limits), params, gsm=gsm
    )


class Simulation:
    """One run on the virtual clock: an event queue and one method per kind of event.

    The server's side is the deployed :class:`server.session.Session` (numbering,
    acknowledgements, samples, the end of a run) around the Navigator; the UGV's is its
    deployed :class:`ugv_client.intake.CommandIntake` (the clock it shares with the
    server, the stale-command filter, the watchdog). Only the links, the camera and the
    physics are simulated.

    As in a deployment, the UGV is connected before it is given a goal: the loop runs
    idle from a few round trips before t = 0, so that the UGV knows the server's clock
    (it moves only on commands it knows to be fresh) and the server has measured the
    link when the goal is set, at t = 0. Everything reported is from t = 0 on.
    """

    RUN_ID = 1

    def __init__(self, config: RunConfig, controller: Controller | None = None) -> None:
        self.config = config
        self.wall0 = time.perf_counter()
        scene = config.scene
        self.start = config.start or scene.start
        camera, command = config.link_delays()
        self.camera_link = OrderedLink(DelayModel(camera, config.seed * 7 + 1))
        self.command_link = OrderedLink(DelayModel(command, config.seed * 7 + 2))
        self.ack_link = OrderedLink(DelayModel(command, config.seed * 7 + 3))  # the same link
        self.camera = Camera(scene, config.camera, seed=config.seed)
        self.body = DiffDrive(self.start, config.ugv, seed=config.seed)
        self.intake = CommandIntake(config.intake)
        self.navigator = navigator_for(config, controller)
        self.session = Session("ugv1", self.navigator)
        self.goal_set = False
        self.clearance = Clearance(scene, config.ugv.radius_m)
        self.contacts = Contacts(scene, config.ugv.radius_m)
        self.replan_ms: list[float] = []
        self.blocked_s = 0.0
        self._calibration = None
        if config.mount is not None:
            geo = scene.geometry
            self._calibration = config.mount.calibration(geo.size_m, (geo.width, geo.height))
        if scene.movers:
            # As a user does, the empty workspace is uploaded before the run: a mover in
            # view at the start must not become part of the map.
            empty = decode_image(self.camera.jpeg_of(self.seen(self.camera.empty_frame())))
            loaded = image_map(empty, scene.geometry.size_m)
            assert loaded.obstacles is not None
            self.navigator.set_obstacle_map(loaded.obstacles, background=empty)
        self.queue: list[tuple[float, int, int, Any]] = []
        self._counter = 0
        self.t_phys = 0.0
        self.path_length = 0.0
        self.min_clear = self.clearance(self.start[0], self.start[1])
        self.collided = self.min_clear < 0
        self.trajectory = [(self.start[0], self.start[1])]
        self.samples: list[Sample] = []
        self.records: list[SampleRecord] = []  # the session's, as the server stores them
        self.commands: list[CommandMsg] = []  # as sent on the wire
        self.reference: npt.NDArray[np.float64] | None = None
        self.end_time: float | None = None
        self.unreachable_since: float | None = None
        self.frame_period = 1.0 / config.camera.fps
        self._outcome: RunResult | None = None

        self.t_phys = -warmup_frames(config) * self.frame_period
        self.push(self.t_phys, Kind.CAMERA, 0)
        self.push(0.0, Kind.GOAL, config.goal_xy or scene.goal_xy)

    def push(self, t: float, kind: Kind, payload: Any) -> None:
        self._counter += 1
        heapq.heappush(self.queue, (t, int(kind), self._counter, payload))

    def run(self) -> RunResult:
        """Process events until the run is over; then let the last acknowledgements in
        (the server completes a run once they are), and return the outcome."""
        handlers: dict[Kind, Callable[[float, Any], None]] = {
            Kind.GOAL: self.on_goal,
            Kind.CAMERA: self.on_camera,
            Kind.FRAME: self.on_frame,
            Kind.COMMAND: self.on_command,
            Kind.ACK: self.on_ack,
            Kind.WORLD: self.on_world,
        }
        while self.queue:
            t, kind, _, payload = heapq.heappop(self.queue)
            if self._outcome is None and t > self.config.max_time_s:
                break
            if self._outcome is not None:
                if kind in (Kind.CAMERA, Kind.FRAME) or not self.session.closing:
                    continue  # the run is over: only what is in flight still counts
                if t > self.session.closing[0].deadline:
                    break
            self.advance_to(t)
            if self.collided and self._outcome is None:
                self.end_time = self.t_phys
                self._finish()
                break
            handlers[Kind(kind)](t, payload)
            self._store_ready(t)
        if self._outcome is None:
            self._finish()
        self._store_ready(math.inf, force=True)
        assert self._outcome is not None
        self._outcome.records = self.records
        return self._outcome

    # -- events ---------------------------------------------------------------------
    def advance_to(self, t_end: float) -> None:
        while self.t_phys < t_end - 1e-12 and not self.collided:
            step_end = min(t_end, self.t_phys + PHYSICS_STEP_S)
            expiry = self.intake.expires_at()
            if self.t_phys < expiry < step_end:
                step_end = expiry  # the watchdog stops the UGV mid-step
            v, w = self.intake.twist(self.t_phys)
            t0, x0, y0 = self.t_phys, self.body.state.x, self.body.state.y
            self.body.advance(step_end - self.t_phys, v, w)
            self.t_phys = step_end
            if self._outcome is not None or not self.goal_set:
                continue  # before the goal and after the end: physics only
            x1, y1 = self.body.state.x, self.body.state.y
            self.path_length += math.hypot(x1 - x0, y1 - y0)
            self.trajectory.append((x1, y1))
            c = self.clearance(x1, y1)
            if self.config.scene.movers:
                dt = max(self.t_phys - t0, 1e-9)  # the UGV's true velocity over the step
                vx, vy = (x1 - x0) / dt, (y1 - y0) / dt
                c = min(c, self.contacts.clearance(self.t_phys, x1, y1, vx, vy))
            self.min_clear = min(self.min_clear, c)
            if c < 0 and (self.clearance(x1, y1) < 0 or self.contacts.collided):
                self.collided = True

    def on_goal(self, t: float, goal: tuple[float, float]) -> None:
        """Set the goal and, as the server does, plan at once from the pose last seen
        (before any frame, the plan waits for the first)."""
        self.navigator.set_goal(goal)
        self.goal_set = True
        self._plan()

    def _plan(self) -> None:
        navigator = self.navigator
        job = navigator.next_job()
        if job is None:
            return
        navigator.plan_finished(job.run())
        if navigator.plan is not None:
            self.reference = self.session.reference_path()
            self.session.start_run(self.RUN_ID)  # as the server does once a plan is ready

    def on_camera(self, t: float, seq: int) -> None:
        if self.config.mount is None:
            jpeg = self.camera.jpeg(self.body.state.pose, t)
        else:
            jpeg = self.camera.jpeg_of(self.seen(self.camera.frame(self.body.state.pose, t)))
        self.push(self.camera_link.arrival(t), Kind.FRAME, (seq, t, jpeg))
        self.push(t + self.frame_period, Kind.CAMERA, seq + 1)

    def seen(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """The rendered top-down view as the server gets it: through the tilted mount
        and rectified with its calibration, when there is one."""
        if self.config.mount is None or self._calibration is None:
            return image
        return self._calibration.rectify(self.config.mount.view(image))

    def on_frame(self, t: float, payload: tuple[int, float, bytes]) -> None:
        seq, t_capture, jpeg = payload
        navigator, session = self.navigator, self.session
        image = decode_image(jpeg)
        command = session.on_frame(image, seq, t_capture, t)
        if command is None:
            return  # the GSM dropped a stale frame: nothing is sent
        self.push(self.command_link.arrival(t), Kind.COMMAND, command)
        job = navigator.world_job(image, t_capture, t)  # once the command is sent, as the
        if job is not None:  # server does
            result = job.run()
            if self.config.world_lag_s > 0:
                self.push(t + self.config.world_lag_s, Kind.WORLD, result)
            else:
                self.on_world(t, result)
        self._plan()
        if self.goal_set and navigator.state == NavState.BLOCKED:
            self.blocked_s += self.frame_period
        if self.goal_set:
            self._sample(t, command)
        self.commands.append(command)
        state = navigator.state
        if state == NavState.ARRIVED:
            self.end_time = t
            self._finish()
        elif state == NavState.UNREACHABLE:
            if self.unreachable_since is None:
                self.unreachable_since = t
            if t - self.unreachable_since >= self.config.settle_s:
                self.end_time = t
                self._finish()
        elif state == NavState.IDLE and navigator.last_error is not None:
            self.end_time = t
            self._finish()

    def on_world(self, t: float, result: WorldResult) -> None:
        replans = self.navigator.replans
        self.session.world_finished(result, t)
        if self.navigator.replans > replans:
            self.replan_ms.append(self.navigator.replan_log[-1][1])

    def on_command(self, t: float, command: CommandMsg) -> None:
        ack = self.intake.take(command, t, self.body.state.pose)
        self.push(self.ack_link.arrival(t), Kind.ACK, ack)

    def on_ack(self, t: float, ack: AckMsg) -> None:
        record = self.session.on_ack(ack, t)
        if record is not None:
            self.records.append(record)

    # -- what is kept ---------------------------------------------------------------
    def _sample(self, t: float, command: CommandMsg) -> None:
        self.samples.append(step_sample(t, self.navigator, self.body, command, self.reference))

    def _store_ready(self, now: float, force: bool = False) -> None:
        session = self.session
        for sample in session.overdue(now):
            self.records.append(sample)
        for run, samples in session.ready_runs(now, force):
            self.records.extend(samples)
            session.run_closed(run)

    def _finish(self) -> None:
        """The outcome, as of now: what happens after (the last acknowledgements) only
        completes the session's records."""
        config = self.config
        stats = error_stats(self.samples)
        state = self.navigator.state
        last_error = self.navigator.last_error
        error_text = str(last_error) if last_error is not None else None
        if state == NavState.UGV_LOST or (state not in (NavState.IDLE, NavState.UNREACHABLE)):
            error_text = error_text if state == NavState.UGV_LOST else None
        self.session.end_run(state.value, self.t_phys)
        self._outcome = RunResult(
            arrived=state == NavState.ARRIVED,
            collided=self.collided,
            time_s=self.end_time
            if self.end_time is not None
            else min(self.t_phys, config.max_time_s),
            path_length_m=self.path_length,
            distance_error_cm=stats,
            min_clearance_cm=100 * self.min_clear,
            final_state="collided" if self.collided else state.value,
            wall_s=time.perf_counter() - self.wall0,
            error=error_text,
            reference_path=self.reference if self.reference is not None else np.zeros((0, 2)),
            trajectory=np.array(self.trajectory),
            samples=self.samples,
            struck=self.contacts.struck,
            replans=self.navigator.replans,
            replan_ms=self.replan_ms,
            blocked_s=self.blocked_s,
            prediction_cm=prediction_stats(self.navigator),
        )
