"""The virtual-time harness for a fleet: several UGVs under one camera.

The single-UGV harness (:mod:`experiments.harness`) grown to N UGVs: one camera and
its one link to the server, and per UGV its own command link, intake, physics,
Navigator and Session. The server's side is the deployed glue of
:mod:`server.fleet` (every UGV found in one pass over the frame, each told of the
others once the frame's commands are out), exactly as the server's frame loop runs it.

UGV-UGV contacts are judged on the true poses at every physics step: two bodies closer
than the sum of their radii are a contact (counted once while it lasts).
"""

from __future__ import annotations

import heapq
import math
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
import numpy.typing as npt

from camera_sim.camera import Camera
from camera_sim.scenes import Pose, Scene, scene_from_scenario
from experiments.harness import (
    Clearance,
    Contacts,
    Kind,
    RunConfig,
    RunResult,
    Sample,
    error_stats,
    navigator_for,
    step_sample,
    warmup_frames,
)
from server.fleet import locate_fleet, tell_peers
from server.maps import image_map
from server.navigator import Navigator, NavState, WorldResult
from server.planning.hpf import HarmonicPlanner
from server.session import SampleRecord, Session
from server.vision.live import LiveObstacles
from shared.delay import DelayModel, OrderedLink
from shared.images import decode_image
from shared.scenario import Scenario
from shared.wire import AckMsg, CommandMsg
from ugv_client.intake import CommandIntake
from ugv_client.kinematics import DiffDrive

PHYSICS_STEP_S = 0.01


@dataclass
class Agent:
    """One UGV of the fleet: its physics and intake, and the server's session of it."""

    ugv_id: str
    marker: int | None
    start: Pose
    goal_xy: tuple[float, float]
    body: DiffDrive
    intake: CommandIntake
    session: Session
    command_link: OrderedLink
    ack_link: OrderedLink
    contacts: Contacts
    trajectory: list[tuple[float, float]] = field(default_factory=list)
    samples: list[Sample] = field(default_factory=list)
    records: list[SampleRecord] = field(default_factory=list)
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
    def navigator(self) -> Navigator:
        return self.session.navigator

    @property
    def done(self) -> bool:
        return self.result is not None


@dataclass
class FleetResult:
    """A fleet run: each UGV's :class:`RunResult`, and the UGVs' contacts."""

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


def markers_of(spec: Scenario) -> list[int | None]:
    """Each UGV's marker: its entry's ``marker``, else its place in the list (a single
    UGV with no marker given carries the disc marking, as the paper's did)."""
    out: list[int | None] = []
    for k, entry in enumerate(spec.ugvs):
        given = entry.marker
        out.append(given if given is not None else (k if len(spec.ugvs) > 1 else None))
    return out


class FleetSimulation:
    """A fleet run on the virtual clock; ``base`` gives every setting but the scene,
    start and goal (those come from ``spec``, one UGV per entry)."""

    def __init__(self, spec: Scenario, base: RunConfig | None = None) -> None:
        self.wall0 = time.perf_counter()
        self.spec = spec
        scene = scene_from_scenario(spec, 0)
        self.scene: Scene = scene
        cfg = base or RunConfig(scene=scene)
        self.config = replace(cfg, scene=scene)
        c = self.config
        camera_delay, command_delay = c.link_delays()
        self.camera = Camera(scene, c.camera, seed=c.seed)
        self.camera_link = OrderedLink(DelayModel(camera_delay, c.seed * 7 + 1))
        self.clearance = Clearance(scene, c.ugv.radius_m)
        # As a user does, the empty workspace is uploaded before the run: the UGVs at
        # their starts must not become part of the map.
        empty = decode_image(self.camera.jpeg_of(self.camera.empty_frame()))
        loaded = image_map(empty, scene.geometry.size_m)
        assert loaded.obstacles is not None
        planner: HarmonicPlanner | None = None
        # One live model for the fleet, as the server keeps one: each frame observed once.
        shared: LiveObstacles | None = None
        self.agents: list[Agent] = []
        for k, (entry, marker) in enumerate(zip(spec.ugvs, markers_of(spec), strict=True)):
            start: Pose = (entry.start[0], entry.start[1], math.radians(entry.start[2]))
            nav = navigator_for(c)
            nav.set_obstacle_map(loaded.obstacles, background=empty, live=shared)
            shared = nav.live
            if c.make_planner is HarmonicPlanner and c.live:
                # One factorization of the map for the fleet, as the server keeps one.
                if planner is None:
                    planner = HarmonicPlanner(loaded.obstacles.free, scene.geometry)
                    planner.prepare_live()
                nav._planner = planner
            seed = c.seed * 7 + 10 * (k + 1)
            self.agents.append(
                Agent(
                    entry.id,
                    marker,
                    start,
                    (entry.goal[0], entry.goal[1]),
                    DiffDrive(start, c.ugv, seed=c.seed + 101 * k),
                    CommandIntake(c.intake),
                    Session(entry.id, nav, marker=marker),
                    OrderedLink(DelayModel(command_delay, seed + 2)),
                    OrderedLink(DelayModel(command_delay, seed + 3)),
                    Contacts(scene, c.ugv.radius_m),
                    trajectory=[(start[0], start[1])],
                    min_clear=self.clearance(start[0], start[1]),
                )
            )
        self.sessions = [a.session for a in self.agents]
        self.touching: set[tuple[int, int]] = set()
        self.contacts: list[tuple[float, str, str]] = []
        self.queue: list[tuple[float, int, int, Any]] = []
        self._counter = 0
        self.goal_set = False
        self.frame_period = 1.0 / c.camera.fps
        self.t_phys = -warmup_frames(c) * self.frame_period
        self.push(self.t_phys, Kind.CAMERA, 0)
        self.push(0.0, Kind.GOAL, None)

    def push(self, t: float, kind: Kind, payload: Any) -> None:
        self._counter += 1
        heapq.heappush(self.queue, (t, int(kind), self._counter, payload))

    def run(self) -> FleetResult:
        handlers: dict[Kind, Callable[[float, Any], None]] = {
            Kind.GOAL: self.on_goal,
            Kind.CAMERA: self.on_camera,
            Kind.FRAME: self.on_frame,
            Kind.COMMAND: self.on_command,
            Kind.ACK: self.on_ack,
            Kind.WORLD: self.on_world,
        }
        max_t = self.config.max_time_s
        while self.queue:
            t, kind, _, payload = heapq.heappop(self.queue)
            if t > max_t:
                break
            if all(a.done for a in self.agents):
                if kind in (Kind.CAMERA, Kind.FRAME):
                    continue
                if not any(a.session.closing for a in self.agents):
                    break
            self.advance_to(t)
            for a in self.agents:
                if a.collided and not a.done:
                    a.end_time = self.t_phys
                    self._finish(a)
            handlers[Kind(kind)](t, payload)
            self._store_ready(t)
        for a in self.agents:
            if not a.done:
                self._finish(a)
        self._store_ready(math.inf, force=True)
        results = {}
        for a in self.agents:
            assert a.result is not None
            a.result.records = a.records
            results[a.ugv_id] = a.result
        return FleetResult(
            results,
            len(self.contacts),
            self.contacts,
            {a.ugv_id: a.yielding_s for a in self.agents},
            time.perf_counter() - self.wall0,
        )

    # -- events -----------------------------------------------------------------------
    def advance_to(self, t_end: float) -> None:
        while self.t_phys < t_end - 1e-12:
            step_end = min(t_end, self.t_phys + PHYSICS_STEP_S)
            for a in self.agents:
                expiry = a.intake.expires_at()
                if self.t_phys < expiry < step_end:
                    step_end = expiry  # a watchdog stops its UGV mid-step
            t0 = self.t_phys
            for a in self.agents:
                v, w = a.intake.twist(t0)
                x0, y0 = a.body.state.x, a.body.state.y
                if a.collided:
                    continue  # a UGV that hit something stays where it hit
                a.body.advance(step_end - t0, v, w)
                if a.done or not self.goal_set:
                    continue
                x1, y1 = a.body.state.x, a.body.state.y
                a.path_length += math.hypot(x1 - x0, y1 - y0)
                a.trajectory.append((x1, y1))
                c = self.clearance(x1, y1)
                if self.scene.movers:
                    dt = max(step_end - t0, 1e-9)
                    vx, vy = (x1 - x0) / dt, (y1 - y0) / dt
                    c = min(c, a.contacts.clearance(step_end, x1, y1, vx, vy))
                a.min_clear = min(a.min_clear, c)
                if c < 0 and (self.clearance(x1, y1) < 0 or a.contacts.collided):
                    a.collided = True
            self.t_phys = step_end
            if self.goal_set:
                self._judge_contacts(step_end)

    def _judge_contacts(self, t: float) -> None:
        r = self.config.ugv.radius_m
        for i, a in enumerate(self.agents):
            for j in range(i + 1, len(self.agents)):
                b = self.agents[j]
                d = math.hypot(a.body.state.x - b.body.state.x, a.body.state.y - b.body.state.y)
                pair = (i, j)
                if d >= 2 * r:
                    self.touching.discard(pair)
                elif pair not in self.touching:
                    self.touching.add(pair)
                    self.contacts.append((t, a.ugv_id, b.ugv_id))

    def on_goal(self, t: float, _: None) -> None:
        self.goal_set = True
        for a in self.agents:
            a.navigator.set_goal(a.goal_xy)
            self._plan(a)

    def _plan(self, a: Agent) -> None:
        job = a.navigator.next_job()
        if job is None:
            return
        a.navigator.plan_finished(job.run())
        if a.navigator.plan is not None:
            a.reference = a.session.reference_path()
            a.session.start_run(1 + self.agents.index(a))

    def on_camera(self, t: float, seq: int) -> None:
        drawn = [(a.body.state.pose, a.marker) for a in self.agents]
        jpeg = self.camera.jpeg_ugvs(drawn, t)
        self.push(self.camera_link.arrival(t), Kind.FRAME, (seq, t, jpeg))
        self.push(t + self.frame_period, Kind.CAMERA, seq + 1)

    def on_frame(self, t: float, payload: tuple[int, float, bytes]) -> None:
        seq, t_capture, jpeg = payload
        image = decode_image(jpeg)
        seen = locate_fleet(self.sessions, image, self.scene.geometry)
        tell_peers(self.sessions, seen)  # for each one's guard, as the server does
        sent: list[tuple[Agent, CommandMsg]] = []
        for a in self.agents:
            command = a.session.on_frame(image, seq, t_capture, t, seen=seen[a.ugv_id])
            if command is not None:
                self.push(a.command_link.arrival(t), Kind.COMMAND, (a, command))
                sent.append((a, command))
        tell_peers(self.sessions)  # once the commands are out, as the server does
        for a, command in sent:
            nav = a.navigator
            job = nav.world_job(image, t_capture, t)
            if job is not None:
                result = job.run()
                if self.config.world_lag_s > 0:
                    self.push(t + self.config.world_lag_s, Kind.WORLD, (a, result))
                else:
                    self.on_world(t, (a, result))
            self._plan(a)
            if a.done or not self.goal_set:
                continue
            if nav.state == NavState.BLOCKED:
                a.blocked_s += self.frame_period
            if nav.state == NavState.YIELDING:
                a.yielding_s += self.frame_period
            self._sample(a, t, command)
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
        record = a.session.on_ack(ack, t)
        if record is not None:
            a.records.append(record)

    # -- what is kept -------------------------------------------------------------------
    def _sample(self, a: Agent, t: float, command: CommandMsg) -> None:
        a.samples.append(step_sample(t, a.navigator, a.body, command, a.reference))

    def _store_ready(self, now: float, force: bool = False) -> None:
        for a in self.agents:
            for sample in a.session.overdue(now):
                a.records.append(sample)
            for run, samples in a.session.ready_runs(now, force):
                a.records.extend(samples)
                a.session.run_closed(run)

    def _finish(self, a: Agent) -> None:
        stats = error_stats(a.samples)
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
            distance_error_cm=stats,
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
        )


def run_fleet(spec: Scenario, base: RunConfig | None = None) -> FleetResult:
    """Simulate the scenario's UGVs together to their goals (or the time limit)."""
    return FleetSimulation(spec, base).run()
