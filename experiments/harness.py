"""The virtual-time harness: the whole loop of the paper's Fig. 9, on a virtual clock,
for one UGV or a fleet under one camera.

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
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field, replace
from enum import IntEnum
from typing import Any

import numpy as np
import numpy.typing as npt

from camera_sim.camera import Camera
from camera_sim.scenes import scene_from_scenario
from experiments.run_types import (
    FleetResult,
    RunConfig,
    RunResult,
    UGVEntry,
    entries_of,
)
from experiments.scoring import (
    Clearance,
    Contacts,
    PeerContacts,
    Sample,
    error_stats,
    prediction_stats,
    step_sample,
)
from server.actions import Action, SampleRecord, Send, StoreSample
from server.control.gsm import DriveModel
from server.control.quadratic import Controller
from server.fleet_loop import locate_fleet, tell_peers
from server.link import LinkState
from server.maps import image_map
from server.nav_states import NavigatorParams, NavState
from server.navigator import Navigator
from server.navigator_factory import NavigatorSpec, Workspace
from server.planning.hpf import HarmonicPlanner
from server.pose_gate import PoseGateParams
from server.session import Session
from server.vision.live import LiveObstacles
from server.world import WorldResult
from shared.delay import DelayModel, OrderedLink
from shared.images import decode_image
from shared.scenario import Scenario
from shared.wire import AckMsg, CommandMsg
from ugv_client.intake import CommandIntake
from ugv_client.kinematics import DiffDrive, UGVParams

PHYSICS_STEP_S = 0.01


class Kind(IntEnum):
    # Order breaks ties at equal times: the goal is set before the frame it is set at,
    # and commands land before the next frame is taken.
    GOAL = -1
    COMMAND = 0
    ACK = 1
    WORLD = 2  # a live-world job's result (see RunConfig.world_lag_s)
    FRAME = 3
    CAMERA = 4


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


def spec_for(config: RunConfig, controller: Controller | None = None) -> NavigatorSpec:
    """The steering a server would run for this UGV: its controller saturated to the
    UGV's drive, and the GSM predicting that drive."""
    params = NavigatorParams(
        make_planner=config.make_planner,
        blocked_wait_s=config.blocked_wait_s,
        peer_guard=config.peer_guard,
        pose_gate=PoseGateParams(mode=config.pose_gate),
    )
    if not config.live:
        params = params.model_copy(update={"live": None})
    return NavigatorSpec(
        config.controller.for_drive(config.ugv),
        params,
        config.gsm,
        config.gsm_schedule,
        drive_model(config.ugv),
        controller,
    )


def navigator_for(config: RunConfig, controller: Controller | None = None) -> Navigator:
    """A Navigator as a server would run it for this UGV, on the scene's grid alone
    (for tests that drive one by hand; a simulation's come from its sessions)."""
    return spec_for(config, controller).build(Workspace(config.scene.geometry), LinkState())


@dataclass
class Agent:
    """One UGV of the simulation: its physics and intake, its links, the server's
    session of it, and what is scored of its run."""

    entry: UGVEntry
    body: DiffDrive
    intake: CommandIntake
    session: Session
    command_link: OrderedLink
    ack_link: OrderedLink
    contacts: Contacts
    run_id: int
    trajectory: list[tuple[float, float]] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    records: list[SampleRecord] = field(default_factory=list)  # as the server stores them
    commands: list[CommandMsg] = field(default_factory=list)  # as sent on the wire
    reference: npt.NDArray[np.float64] | None = None
    path_length: float = 0.0
    min_clear: float = math.inf
    collided: bool = False
    end_time: float | None = None
    unreachable_since: float | None = None
    replan_ms: list[float] = field(default_factory=list)
    blocked_s: float = 0.0
    yielding_s: float = 0.0
    result: RunResult | None = None

    @property
    def ugv_id(self) -> str:
        return self.entry.ugv_id

    @property
    def navigator(self) -> Navigator:
        return self.session.navigator

    @property
    def done(self) -> bool:
        return self.result is not None


class Simulation:
    """N UGVs under one camera on the virtual clock: an event queue and one method per
    kind of event. A single UGV is N = 1.

    The server's side is the deployed :class:`server.session.Session` of each UGV
    (numbering, acknowledgements, samples, the end of a run) around its Navigator, and
    the deployed fleet glue of :mod:`server.fleet_loop` (every UGV found in one pass
    over the frame, each told of the others), in the order the server's frame loop
    runs them; the UGV's is its deployed :class:`ugv_client.intake.CommandIntake` (the
    clock it shares with the server, the stale-command filter, the watchdog). Only the
    links, the camera and the physics are simulated.

    As in a deployment, the UGVs are connected before they are given goals: the loop
    runs idle from a few round trips before t = 0, so that each UGV knows the server's
    clock (it moves only on commands it knows to be fresh) and the server has measured
    the link when the goals are set, at t = 0. Everything reported is from t = 0 on.
    """

    def __init__(
        self,
        config: RunConfig,
        ugvs: Sequence[UGVEntry] | None = None,
        controller: Controller | None = None,
    ) -> None:
        """``ugvs`` None: one UGV, from the config's (or the scene's) start and goal.
        ``controller`` replaces the one the config describes (to instrument it; one
        UGV only)."""
        self.wall0 = time.perf_counter()
        self.config = config
        scene = self.scene = config.scene
        if ugvs is None:
            start = config.start or scene.start
            ugvs = [UGVEntry("ugv1", start, config.goal_xy or scene.goal_xy)]
        if controller is not None and len(ugvs) > 1:
            raise ValueError("an instrumented controller is for one UGV")
        camera, command = config.link_delays()
        seed = config.seed
        self.camera_link = OrderedLink(DelayModel(camera, seed * 7 + 1))
        self.camera = Camera(scene, config.camera, seed=seed)
        self.clearance = Clearance(scene, config.ugv.radius_m)
        self.peer_contacts = PeerContacts(config.ugv.radius_m)
        self._calibration = None
        if config.mount is not None:
            geo = scene.geometry
            self._calibration = config.mount.calibration(geo.size_m, (geo.width, geo.height))
        spec = spec_for(config, controller)
        workspace = self._workspace(spec, len(ugvs))
        self.agents: list[Agent] = []
        for k, entry in enumerate(ugvs):
            # A lone UGV keeps the links' and the body's seeds it always had; a fleet's
            # each get their own.
            link_seed = seed * 7 if len(ugvs) == 1 else seed * 7 + 10 * (k + 1)
            start = entry.start
            self.agents.append(
                Agent(
                    entry,
                    DiffDrive(start, config.ugv, seed=seed + 101 * k),
                    CommandIntake(config.intake),
                    Session(entry.ugv_id, spec, workspace, marker=entry.marker),
                    OrderedLink(DelayModel(command, link_seed + 2)),
                    OrderedLink(DelayModel(command, link_seed + 3)),  # the same link
                    Contacts(scene, config.ugv.radius_m),
                    run_id=k + 1,
                    trajectory=[(start[0], start[1])],
                    min_clear=self.clearance(start[0], start[1]),
                )
            )
        for a in self.agents:
            a.collided = a.min_clear < 0
        self.sessions = [a.session for a in self.agents]
        self.queue: list[tuple[float, int, int, Any]] = []
        self._counter = 0
        self.goal_set = False
        self.frame_period = 1.0 / config.camera.fps
        self.t_phys = -warmup_frames(config) * self.frame_period
        self.push(self.t_phys, Kind.CAMERA, 0)
        self.push(0.0, Kind.GOAL, None)

    def _workspace(self, spec: NavigatorSpec, n: int) -> Workspace:
        """The map the UGVs start on. As a user does, the empty workspace is uploaded
        before a run with movers or several UGVs, so that neither a mover in view nor a
        UGV at its start becomes part of the map; a lone UGV among still obstacles maps
        the first frame, as the paper's did. A fleet shares one live model and one
        factorization of the field, as the server keeps them."""
        scene, geometry = self.scene, self.scene.geometry
        if n == 1 and not scene.movers:
            return Workspace(geometry)
        empty = decode_image(self.camera.jpeg_of(self.seen(self.camera.empty_frame())))
        loaded = image_map(empty, geometry.size_m)
        assert loaded.obstacles is not None
        obstacles = loaded.obstacles
        live_params = spec.params.live
        if n == 1 or live_params is None:
            return Workspace(geometry, obstacles, empty)
        planner = None
        if self.config.make_planner is HarmonicPlanner:
            planner = HarmonicPlanner(obstacles.free, geometry)
            planner.prepare_live()
        live = LiveObstacles(empty, obstacles, live_params)
        return Workspace(geometry, obstacles, empty, live, planner)

    # -- one UGV's view, for the callers that run one -----------------------------------
    @property
    def session(self) -> Session:
        return self.agents[0].session

    @property
    def navigator(self) -> Navigator:
        return self.agents[0].navigator

    @property
    def intake(self) -> CommandIntake:
        return self.agents[0].intake

    @property
    def commands(self) -> list[CommandMsg]:
        return self.agents[0].commands

    @property
    def records(self) -> list[SampleRecord]:
        return self.agents[0].records

    @property
    def done(self) -> bool:
        return all(a.done for a in self.agents)

    # -- the event loop -----------------------------------------------------------------
    def push(self, t: float, kind: Kind, payload: Any) -> None:
        self._counter += 1
        heapq.heappush(self.queue, (t, int(kind), self._counter, payload))

    def step(self) -> bool:
        """Process the next event; False once the simulation is over. Once every run
        is over, only what is in flight still counts: the last acknowledgements, which
        the server waits for (briefly) before it completes a run."""
        handlers: dict[Kind, Callable[[float, Any], None]] = {
            Kind.GOAL: self.on_goal,
            Kind.CAMERA: self.on_camera,
            Kind.FRAME: self.on_frame,
            Kind.COMMAND: self.on_command,
            Kind.ACK: self.on_ack,
            Kind.WORLD: self.on_world,
        }
        if not self.queue:
            return False
        t, kind, _, payload = heapq.heappop(self.queue)
        if self.done:
            closing = [run for s in self.sessions for run in s.closing]
            if not closing or t > min(run.deadline for run in closing):
                return False
            if kind in (Kind.CAMERA, Kind.FRAME):
                return True
        elif t > self.config.max_time_s:
            return False
        self.advance_to(t)
        for a in self.agents:
            if a.collided and not a.done:
                a.end_time = self.t_phys
                self._finish(a)
        if not (self.done and kind in (Kind.CAMERA, Kind.FRAME)):
            handlers[Kind(kind)](t, payload)
        self._store_ready(t)
        return True

    def run_all(self) -> list[RunResult]:
        """Process events until every run is over; each UGV's outcome."""
        while self.step():
            pass
        for a in self.agents:
            if not a.done:
                self._finish(a)
        self._store_ready(math.inf, force=True)
        results = []
        for a in self.agents:
            assert a.result is not None
            a.result.records = a.records
            results.append(a.result)
        return results

    def run(self) -> RunResult:
        """The run of a single UGV (N = 1)."""
        if len(self.agents) != 1:
            raise ValueError("run() is for one UGV; use run_fleet() for several")
        return self.run_all()[0]

    def run_fleet(self) -> FleetResult:
        results = self.run_all()
        return FleetResult(
            {a.ugv_id: r for a, r in zip(self.agents, results, strict=True)},
            len(self.peer_contacts.found),
            self.peer_contacts.found,
            {a.ugv_id: a.yielding_s for a in self.agents},
            time.perf_counter() - self.wall0,
        )

    # -- events ---------------------------------------------------------------------
    def advance_to(self, t_end: float) -> None:
        while self.t_phys < t_end - 1e-12:
            if all(a.collided for a in self.agents):
                return  # nothing moves any more
            step_end = min(t_end, self.t_phys + PHYSICS_STEP_S)
            for a in self.agents:
                expiry = a.intake.expires_at()
                if self.t_phys < expiry < step_end:
                    step_end = expiry  # a watchdog stops its UGV mid-step
            t0 = self.t_phys
            for a in self.agents:
                if a.collided:
                    continue  # a UGV that hit something stays where it hit
                v, w = a.intake.twist(t0)
                x0, y0 = a.body.state.x, a.body.state.y
                a.body.advance(step_end - t0, v, w)
                if a.done or not self.goal_set:
                    continue  # before the goal and after the end: physics only
                x1, y1 = a.body.state.x, a.body.state.y
                a.path_length += math.hypot(x1 - x0, y1 - y0)
                a.trajectory.append((x1, y1))
                c = self.clearance(x1, y1)
                if self.scene.movers:
                    dt = max(step_end - t0, 1e-9)  # the UGV's true velocity over the step
                    vx, vy = (x1 - x0) / dt, (y1 - y0) / dt
                    c = min(c, a.contacts.clearance(step_end, x1, y1, vx, vy))
                a.min_clear = min(a.min_clear, c)
                if c < 0 and (self.clearance(x1, y1) < 0 or a.contacts.collided):
                    a.collided = True
            self.t_phys = step_end
            if self.goal_set and len(self.agents) > 1:
                self.peer_contacts.judge(
                    step_end, [(a.ugv_id, a.body.state.x, a.body.state.y) for a in self.agents]
                )

    def on_goal(self, t: float, goal: tuple[float, float] | None) -> None:
        """Set each UGV's goal (``goal``: a lone UGV's, instead of its own) and, as the
        server does, plan at once from the pose last seen (before any frame, the plan
        waits for the first)."""
        self.goal_set = True
        for a in self.agents:
            a.navigator.set_goal(goal if goal is not None else a.entry.goal_xy)
            self._plan(a)

    def _plan(self, a: Agent) -> None:
        job = a.navigator.next_job()
        if job is None:
            return
        a.session.plan_finished(job.run())
        if a.navigator.plan is not None:
            a.reference = a.session.reference_path()
            a.session.start_run(a.run_id)  # as the server does once a plan is ready

    def on_camera(self, t: float, seq: int) -> None:
        drawn = [(a.body.state.pose, a.entry.marker) for a in self.agents]
        if self.config.mount is None:
            jpeg = self.camera.jpeg_ugvs(drawn, t)
        else:
            jpeg = self.camera.jpeg_of(self.seen(self.camera.frame_ugvs(drawn, t)))
        self.push(self.camera_link.arrival(t), Kind.FRAME, (seq, t, jpeg))
        self.push(t + self.frame_period, Kind.CAMERA, seq + 1)

    def seen(self, image: npt.NDArray[np.uint8]) -> npt.NDArray[np.uint8]:
        """The rendered top-down view as the server gets it: through the tilted mount
        and rectified with its calibration, when there is one."""
        if self.config.mount is None or self._calibration is None:
            return image
        return self._calibration.rectify(self.config.mount.view(image))

    def on_frame(self, t: float, payload: tuple[int, float, bytes]) -> None:
        """A frame at the server: every UGV located in one pass, each one's command
        sent, then (the commands out) each one's live world looked at."""
        seq, t_capture, jpeg = payload
        image = decode_image(jpeg)
        seen = locate_fleet(self.sessions, image, self.scene.geometry)
        tell_peers(self.sessions, seen)  # for each one's guard, as the server does
        sent: list[tuple[Agent, CommandMsg]] = []
        for a in self.agents:
            actions = a.session.on_frame(image, seq, t_capture, t, seen=seen[a.ugv_id])
            self._carry_out(a, t, actions)  # nothing: the GSM dropped a stale frame
            sent.extend((a, action.msg) for action in actions if isinstance(action, Send))
        tell_peers(self.sessions)  # once the commands are out, as the server does
        for a, command in sent:
            self._see(a, image, t_capture, t)
            self._plan(a)
            a.commands.append(command)
            if a.done or not self.goal_set:
                continue
            self._score_frame(a, t, command)

    def _see(self, a: Agent, image: npt.NDArray[np.uint8], t_capture: float, t: float) -> None:
        work = a.navigator.world_job(image, t_capture, t)
        if work.offer is not None:
            work.offer.run()
        if work.job is None:
            return
        result = work.job.run()
        if self.config.world_lag_s > 0:
            self.push(t + self.config.world_lag_s, Kind.WORLD, (a, result))
        else:
            self.on_world(t, (a, result))

    def _score_frame(self, a: Agent, t: float, command: CommandMsg) -> None:
        """What a frame's command adds to the UGV's score, and whether its run is over:
        arrived, given up as unreachable (watched for ``settle_s`` first), or stopped
        with an error."""
        nav = a.navigator
        if nav.state == NavState.BLOCKED:
            a.blocked_s += self.frame_period
        if nav.state == NavState.YIELDING:
            a.yielding_s += self.frame_period
        a.samples.append(step_sample(t, nav, a.body, command, a.reference))
        state = nav.state
        if state == NavState.ARRIVED:
            a.end_time = t
            self._finish(a)
        elif state == NavState.UNREACHABLE:
            if a.unreachable_since is None:
                a.unreachable_since = t
            if t - a.unreachable_since >= self.config.settle_s:
                a.end_time = t
                self._finish(a)
        elif state == NavState.IDLE and nav.last_error is not None:
            a.end_time = t
            self._finish(a)

    def on_world(self, t: float, payload: tuple[Agent, WorldResult]) -> None:
        a, result = payload
        replans = a.navigator.replans
        a.session.world_finished(result, t)
        if a.navigator.replans > replans:
            a.replan_ms.append(a.navigator.replan_log[-1][1])

    def on_command(self, t: float, payload: tuple[Agent, CommandMsg]) -> None:
        a, command = payload
        ack = a.intake.take(command, t, a.body.state.pose)
        self.push(a.ack_link.arrival(t), Kind.ACK, (a, ack))

    def on_ack(self, t: float, payload: tuple[Agent, AckMsg]) -> None:
        a, ack = payload
        self._carry_out(a, t, a.session.on_ack(ack, t))

    # -- what is kept ---------------------------------------------------------------
    def _carry_out(self, a: Agent, t: float, actions: list[Action]) -> None:
        """Do what the UGV's session called for, as the server's runtime does: a
        command goes down the UGV's link, a sample or a closed run is kept."""
        for action in actions:
            if isinstance(action, Send):
                self.push(a.command_link.arrival(t), Kind.COMMAND, (a, action.msg))
            elif isinstance(action, StoreSample):
                a.records.append(action.sample)
            else:
                a.records.extend(action.samples)
                a.session.run_closed(action.run)

    def _store_ready(self, now: float, force: bool = False) -> None:
        for a in self.agents:
            self._carry_out(a, now, a.session.tick(now, force))

    def _finish(self, a: Agent) -> None:
        """The UGV's outcome, as of now: what happens after (the last
        acknowledgements) only completes the session's records."""
        nav = a.navigator
        state = nav.state
        error_text = str(nav.last_error) if nav.last_error is not None else None
        if state not in (NavState.IDLE, NavState.UNREACHABLE, NavState.UGV_LOST):
            error_text = None
        a.session.end_run(state.value, self.t_phys)
        a.result = RunResult(
            arrived=state == NavState.ARRIVED and not a.collided,
            collided=a.collided,
            time_s=a.end_time
            if a.end_time is not None
            else min(self.t_phys, self.config.max_time_s),
            path_length_m=a.path_length,
            distance_error_cm=error_stats(a.samples),
            min_clearance_cm=100 * a.min_clear,
            final_state="collided" if a.collided else state.value,
            wall_s=time.perf_counter() - self.wall0,
            error=error_text,
            reference_path=a.reference if a.reference is not None else np.zeros((0, 2)),
            trajectory=np.array(a.trajectory),
            samples=a.samples,
            struck=a.contacts.struck,
            replans=nav.replans,
            replan_ms=a.replan_ms,
            blocked_s=a.blocked_s,
            prediction_cm=prediction_stats(nav),
        )


def run(config: RunConfig, controller: Controller | None = None) -> RunResult:
    """Simulate one UGV's run to arrival, collision, an unreachable verdict or the time
    limit. ``controller`` replaces the one ``config.controller`` describes."""
    return Simulation(config, controller=controller).run()


def fleet_simulation(spec: Scenario, base: RunConfig | None = None) -> Simulation:
    """The scenario's UGVs together (one per entry), every other setting from ``base``."""
    scene = scene_from_scenario(spec, 0)
    config = replace(base or RunConfig(scene=scene), scene=scene)
    return Simulation(config, entries_of(spec))


def run_fleet(spec: Scenario, base: RunConfig | None = None) -> FleetResult:
    """Simulate the scenario's UGVs together to their goals (or the time limit)."""
    return fleet_simulation(spec, base).run_fleet()
