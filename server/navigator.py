"""The Navigator: steering for one UGV on one map, a sans-I/O state machine from
camera frames to velocity commands.

Every change of its state is a transition of the one table in :mod:`server.nav_states`
(fired by :meth:`Navigator._fire`, nowhere else); what the live world calls for is
decided by the pure policy of :mod:`server.world`, which returns the event to fire.

Calling contract (its Session drives it, in the server and in the simulation alike):

* ``set_goal(xy)``: the state becomes PLANNING. Then call :meth:`next_job`; when it
  returns a :class:`PlanJob`, run ``job.run()`` wherever suits (the server runs it off
  its event loop) and hand the result to :meth:`plan_finished`.
* ``on_frame(image, seq, t_capture)``: returns the :class:`Command` to send for that
  frame. The UGV is held still (zero command) in every state but NAVIGATING. Once
  the command is sent, :meth:`world_job` hands out what else the frame calls for, and
  :meth:`world_finished` takes its result.

The world is live: each frame is compared with the empty workspace
(:mod:`server.vision.live`), and when what it shows changes the field is re-solved
(:meth:`HarmonicPlanner.replan`). When nothing leaves a way to the goal the UGV stops
and waits, BLOCKED, until a way opens or ``blocked_wait_s`` runs out.
"""

from __future__ import annotations

import math
from collections import deque
from dataclasses import dataclass

import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from server.control.gsm import GainScheduler
from server.control.quadratic import (
    STOP,
    Controller,
    ControlOutput,
    QuadraticCurveController,
    Twist,
)
from server.errors import LinkTooSlow, UGVLinkDown
from server.fleet import Peer, Priority, closing_in
from server.link import LinkState
from server.nav_states import LIVE_STATES, Event, NavState, step
from server.planning.hpf import HarmonicPlanner
from server.planning.interfaces import Plan, Planner
from server.status import LiveStatus, Mover, ReplanTimes
from server.vision.live import LiveObstacles, LiveParams, LiveView
from server.vision.localize import PoseEstimate, UGVNotFound, localize
from server.vision.obstacles import Disc, ObstacleMap, obstacle_map_from_frame
from server.world import (
    NO_PLAN,
    STATIC_MAP,
    BoolGrid,
    FrameOffer,
    PlannerFactory,
    WorldJob,
    WorldResult,
    WorldWork,
)
from shared.errors import GoalUnreachable, IspaceError
from shared.geometry import GridGeometry

REPLAN_LOG = 512  # re-solve times kept for the status's percentiles
RATE_WINDOW_S = 5.0  # replans per second are counted over this


@dataclass(frozen=True, slots=True)
class Command:
    """A velocity command for one frame; seq and t_capture let the loop measure delay."""

    seq: int
    t_capture: float
    linear_x: float
    angular_z: float
    state: NavState
    gain: float = 1.0

    @property
    def twist(self) -> Twist:
        return Twist(self.linear_x, self.angular_z)


@dataclass(frozen=True)
class PlanJob:
    """One planning request: pure, and safe to run on another thread."""

    goal_xy: tuple[float, float]
    start_xy: tuple[float, float]
    free: npt.NDArray[np.bool_]
    geometry: GridGeometry
    planner: Planner | None
    make_planner: PlannerFactory

    def run(self) -> PlanResult:
        """Plan; a GoalUnreachable (or other typed error) comes back as the result."""
        planner = self.planner or self.make_planner(self.free, self.geometry)
        try:
            plan = planner.plan(self.start_xy, self.goal_xy)
        except IspaceError as err:
            return PlanResult(self, planner, None, err)
        prepare = getattr(plan, "prepare", None)
        if prepare is not None:
            prepare()  # off the frame path (the server runs this job on a thread)
        return PlanResult(self, planner, plan, None)


@dataclass(frozen=True)
class PlanResult:
    job: PlanJob
    planner: Planner
    plan: Plan | None
    error: IspaceError | None


class NavigatorParams(BaseModel):
    """The Navigator's own parameters (the controller and the GSM have theirs)."""

    model_config = ConfigDict(frozen=True, extra="forbid", arbitrary_types_allowed=True)

    goal_tolerance_m: float = Field(0.05, gt=0.0, description="goal reached within this")
    make_planner: PlannerFactory = HarmonicPlanner
    live: LiveParams | None = Field(
        default_factory=LiveParams,
        description="obstacles from every frame; None: the map of the upload or the "
        "first frame only (the paper's frozen world)",
    )
    reaction_s: float = Field(
        0.5,
        ge=0.0,
        le=10.0,
        description="what the UGV needs to react to a mover and stop: each mover is "
        "inflated by where it can be this much after its command acts, too",
    )
    peer_guard: bool = Field(
        True,
        description="hold a command that would drive into another UGV sooner than "
        "stopping would (server.fleet.closing_in), whatever the plan, which may lag",
    )
    blocked_wait_s: float = Field(
        30.0,
        gt=0.0,
        description="how long a UGV with no way to its goal waits for one to open before "
        "the goal is given up as unreachable",
    )


class Navigator:
    """Frames and goals in, commands out; see the module docstring for the contract."""

    def __init__(
        self,
        geometry: GridGeometry,
        controller: Controller | None = None,
        params: NavigatorParams | None = None,
        gsm: GainScheduler | None = None,
        *,
        link: LinkState | None = None,
        planner: Planner | None = None,
        priority: Priority = (),
        pose: PoseEstimate | None = None,
    ) -> None:
        """``link`` is the Session's record of the command link, which this Navigator
        reads and never writes; ``planner`` one already made for the map (the runtime
        factorizes the field once, at upload, for every UGV); ``priority`` the UGV's in
        its fleet; ``pose`` where the UGV was last seen (a new map on the same grid)."""
        self.geometry = geometry
        self.link = link if link is not None else LinkState()
        self.controller = controller or QuadraticCurveController()
        self.gsm = gsm
        self.params = params or NavigatorParams()
        self.state = NavState.IDLE
        self.obstacles: ObstacleMap | None = None
        self.goal_xy: tuple[float, float] | None = None
        self.plan: Plan | None = None
        self.pose: PoseEstimate | None = pose
        self.last_output: ControlOutput | None = None
        self.last_error: IspaceError | None = None
        self._planner: Planner | None = planner
        self._job_issued = False
        # The live world: what each frame shows beyond the empty workspace.
        self.live: LiveObstacles | None = None
        self.live_view: LiveView | None = None
        self.replans = 0
        self.replan_log: deque[tuple[float, float]] = deque(maxlen=REPLAN_LOG)  # (now, ms)
        self.blocked_since: float | None = None
        # Which live map the plan was made on: each change of the live map is a new
        # version; STATIC_MAP is the map of the upload or the first frame alone.
        self._live_version = 0
        self._plan_version = STATIC_MAP
        self._tried_version = STATIC_MAP  # the live map the last replan was tried on
        self._last_capture: float | None = None
        self._found = False  # whether the last frame showed the UGV
        self._world_busy = False  # a WorldJob is out (see world_job)
        self._job_out_at: float | None = None  # when it was handed out
        self.world_lag_s = 0.0  # how late re-solves land, smoothed (see world_finished)
        # Bumped whenever a WorldJob's re-solve would no longer apply: a new map, goal
        # or plan, a cancel.
        self._generation = 0
        # The fleet (server.fleet): the other UGVs as last seen (see_peers); this UGV's
        # priority; where it waits while it yields.
        self.peers: tuple[Peer, ...] = ()
        self.priority: Priority = priority
        self.yield_xy: tuple[float, float] | None = None
        self.yielding_to: tuple[str, ...] = ()
        # The peers this frame's command was held for (fleet.closing_in): its plan
        # would have driven into them, which a re-solve has not caught up with yet.
        self.held_by: tuple[str, ...] = ()
        self._yield_plan: Plan | None = None  # the plan that leads to yield_xy
        self._planned_at = -math.inf  # when the live world last made the plan
        self._peer_cells: BoolGrid | None = None
        self._peer_states: tuple[tuple[str, bool, bool], ...] = ()

    # The link as the Session records it (read-only here).
    @property
    def link_up(self) -> bool:
        return self.link.up

    @property
    def ugv_synced(self) -> bool:
        return self.link.synced

    @property
    def link_too_slow(self) -> LinkTooSlow | None:
        return self.link.too_slow

    @property
    def command_delay_s(self) -> float:
        return self.link.command_delay_s

    # -- the one place where state changes -----------------------------------------
    def _fire(self, event: Event) -> bool:
        """Take ``event`` by the table: True if it moved the state (a self-transition
        too), False if the state ignores it. A pair the table does not name raises
        InvalidTransition: a bug in the caller."""
        new = step(self.state, event)
        if new is None:
            return False
        self.state = new
        return True

    # -- inputs ---------------------------------------------------------------------
    def set_obstacle_map(
        self,
        obstacles: ObstacleMap,
        background: npt.NDArray[np.uint8] | None = None,
        live: LiveObstacles | None = None,
        planner: Planner | None = None,
    ) -> None:
        """Use this map (e.g. from an uploaded empty-workspace image) from now on;
        ``background`` is the image it came from, which live frames are compared with
        (None: the next frame is taken as the empty workspace). ``live``: the live model
        of the UGVs under the same camera, to share instead of making one (made from
        this map and background, with these Navigator's live parameters); ``planner``:
        one made for this map already (None: made when a goal is first planned)."""
        if obstacles.free.shape != (self.geometry.height, self.geometry.width):
            raise ValueError("obstacle map does not match the camera geometry")
        self.obstacles = obstacles
        self._planner = planner
        self._generation += 1
        self.live = None
        self.live_view = None
        self._plan_version = STATIC_MAP
        if self.params.live is None:
            return
        if live is not None:
            self.live = live
        elif background is not None:
            self.live = LiveObstacles(background, obstacles, self.params.live)

    def set_goal(self, goal_xy: tuple[float, float]) -> None:
        self.goal_xy = goal_xy
        self.plan = None
        self.yield_xy = None
        self.last_error = None
        self._job_issued = False
        self.blocked_since = None
        self._generation += 1
        self._fire(Event.GOAL_SET)

    def cancel(self) -> None:
        self.goal_xy = None
        self.plan = None
        self.yield_xy = None
        self._generation += 1
        self._fire(Event.CANCEL)

    def next_job(self) -> PlanJob | None:
        """The planning job to run now, once per goal, when a map and a pose exist."""
        if self.state != NavState.PLANNING or self._job_issued or self.goal_xy is None:
            return None
        if self.obstacles is None or self.pose is None:
            return None
        self._job_issued = True
        return PlanJob(
            self.goal_xy,
            (self.pose.x, self.pose.y),
            self.obstacles.free,
            self.geometry,
            self._planner,
            self.params.make_planner,
        )

    def plan_finished(self, result: PlanResult) -> None:
        if self.state != NavState.PLANNING or result.job.goal_xy != self.goal_xy:
            return  # a stale result for a goal since replaced or cancelled
        self._planner = result.planner
        if result.plan is not None:
            self.plan = result.plan
            self._plan_version = STATIC_MAP  # so the next frame replans if need be
            self._generation += 1
            self._fire(Event.PLAN_READY)
        elif isinstance(result.error, GoalUnreachable):
            self.last_error = result.error
            self._fire(Event.PLAN_UNREACHABLE)
        else:
            # Off the map, in an obstacle: nothing to navigate to; stop and say why.
            self.last_error = result.error
            self.goal_xy = None
            self._fire(Event.CANCEL)

    def on_link_down(self) -> None:
        """The UGV's command link dropped (the Session's record says so already). Its
        own watchdog stops it; here a run pauses as lost, and goes on once the link is
        back and the UGV is seen again."""
        if self._fire(Event.UGV_LOST):
            self.last_error = UGVLinkDown("the UGV's command link dropped; waiting for it")

    def on_link_up(self) -> None:
        if isinstance(self.last_error, UGVLinkDown):
            self.last_error = None

    def on_link_too_slow(self, err: LinkTooSlow) -> None:
        """The UGV refuses our commands as too old. It stands still (it executes
        nothing it refuses); here a run pauses, saying why, until :meth:`on_link_fast`."""
        if self._fire(Event.LINK_TOO_SLOW):
            self.last_error = err

    def on_link_fast(self) -> None:
        """The UGV accepts our commands again: a paused run goes on."""
        if isinstance(self.last_error, LinkTooSlow):
            self.last_error = None
        if self._fire(Event.LINK_FAST):
            self._resumed()

    def _resumed(self) -> None:
        """A run that paused while yielding goes back to yielding, not to its goal."""
        if self.yield_xy is not None:
            self._fire(Event.YIELD)

    def interrupted(self, err: IspaceError) -> None:
        """Say why the UGV stands (a new map ended its run): the status shows it."""
        self.last_error = err

    def see_peers(self, peers: tuple[Peer, ...]) -> None:
        """The fleet's other UGVs as last seen (:func:`server.fleet_loop.tell_peers`)."""
        self.peers = peers

    def on_frames_stopped(self) -> None:
        """The camera has gone quiet: a UGV we cannot see is a UGV we must not drive."""
        self._fire(Event.UGV_LOST)

    def on_frame(
        self,
        image: npt.NDArray[np.uint8],
        seq: int,
        t_capture: float,
        now: float | None = None,
        source: int = 0,
        seen: PoseEstimate | UGVNotFound | None = None,
    ) -> Command | None:
        """Localize, update the state, and return the command for this frame.

        ``now`` is when the frame is processed (default: its capture time); ``source``
        tells cameras (or one camera's connections) apart; ``seen`` is where the fleet's
        one pass over the frame found this UGV (:func:`server.fleet.locate`; None: look
        for the disc marking here). With the Gain Scheduler Middleware a stale or
        out-of-order frame is discarded: None, send nothing.
        """
        now = t_capture if now is None else now
        if self.gsm is not None:
            if not self.gsm.preprocessor.accept(seq, t_capture, source):
                return None
            self.gsm.on_frame_latency(now - t_capture)
        hint = (self.pose.row, self.pose.col) if self.pose is not None else None
        try:
            if isinstance(seen, UGVNotFound):
                raise seen
            self.pose = seen if seen is not None else localize(image, self.geometry, hint=hint)
            found = True
        except UGVNotFound as err:
            found = False
            self.last_error = err
        if self.gsm is not None:
            # What the frame shows checks the poses predicted for its time (trust).
            now_seen = self.pose if found else None
            self.gsm.on_seen(
                None if now_seen is None else (now_seen.x, now_seen.y, now_seen.theta), t_capture
            )
        if self.obstacles is None:
            self.obstacles = obstacle_map_from_frame(image, self.geometry)
            if self.params.live is not None:
                # The frame is the empty workspace but for the UGV: what it hides is
                # learned once the UGV drives off.
                disc = self._ugv_disc() if found else None
                self.live = LiveObstacles(
                    image,
                    self.obstacles,
                    self.params.live,
                    background_ugvs=() if disc is None else (disc,),
                )
        twist = STOP
        if found and self.link_up and self._fire(Event.UGV_FOUND):
            self._resumed()
        too_slow = self.link_too_slow
        if too_slow is not None and self._fire(Event.LINK_TOO_SLOW):
            self.last_error = too_slow
        self._found = found
        self.held_by = ()
        if not found or not self.link_up:
            self._fire(Event.UGV_LOST)
        elif self.state == NavState.NAVIGATING:
            twist = self._drive(t_capture, now)
        elif self.state == NavState.YIELDING:
            twist = self._yield(t_capture, now)
        gain = 1.0
        if self.gsm is not None:
            if twist is STOP:
                self.gsm.preprocessor.record(now, STOP)
            gain = self.gsm.gain
        return Command(seq, t_capture, twist.linear_x, twist.angular_z, self.state, gain)

    # -- the live world -----------------------------------------------------------------
    def _ugv_disc(self) -> Disc | None:
        if self.pose is None:
            return None
        assert self.params.live is not None
        radius = self.params.live.robot_radius_m / self.geometry.resolution_m
        return Disc(self.pose.row, self.pose.col, radius + self.params.live.ugv_mask_margin_px)

    def see(self, image: npt.NDArray[np.uint8], t_capture: float, now: float) -> None:
        """What the frame :meth:`on_frame` just took shows beyond the empty workspace,
        and what follows from it: :meth:`world_job`, run at once, then
        :meth:`world_finished`. The server runs the job on a worker thread instead."""
        work = self.world_job(image, t_capture, now)
        if work.offer is not None:
            work.offer.run()
        if work.job is not None:
            self.world_finished(work.job.run(), now)

    def world_job(self, image: npt.NDArray[np.uint8], t_capture: float, now: float) -> WorldWork:
        """The live world's work for this frame, to run in order on the one thread that
        owns the live model (the shell's world worker; the simulation runs it at once):
        the frame's offer to the live model, always, and a :class:`WorldJob` (None with
        the live world off, or while the previous frame's job is still out). Both are
        pure but for the live model and the planner's warm start, which they change,
        so they must never run on two threads at once.

        Call it once the frame's command is sent: the command is steered by the field
        already made, so this work costs the command nothing, and the next frame's
        command has the new field (hence the frame of margin in the inflation below).
        Each mover is inflated by where it can be when that command acts: the frame is
        ``now - t_capture`` old, a command acts ``command_delay_s`` after it is sent,
        the next frame comes a frame later, and the UGV needs ``reaction_s`` to react.
        """
        if self.live is None:
            return WorldWork(None, None)
        disc = self._ugv_disc()  # where it was last seen, if not found now: still not new
        assert self.params.live is not None
        res = self.geometry.resolution_m
        discs = [] if disc is None else [disc]
        for p in self.peers:  # the others are never live obstacles: they are peers
            row, col = self.geometry.world_to_pixel(p.x, p.y)
            discs.append(Disc(row, col, p.radius_m / res + self.params.live.ugv_mask_margin_px))
        # Every frame goes to the model, so that it sees frames in a row even while a
        # re-solve is out: the next job's view then observes those that waited.
        offer = FrameOffer(self.live, image, t_capture, tuple(discs))
        if self._world_busy:
            return WorldWork(offer, None)
        # Its re-solve steers commands until the next one lands: movers are swept that
        # much further too (nothing, when re-solves keep up with the frames).
        horizon = self._reaction_horizon(t_capture, now) + self.world_lag_s
        self._last_capture = t_capture
        self._job_out_at = now
        follow = self._found and self.state in LIVE_STATES
        self._world_busy = True
        job = WorldJob(
            live=self.live,
            t_capture=t_capture,
            horizon_s=horizon,
            follow=follow and self.goal_xy is not None and self.pose is not None,
            blocked=self.state == NavState.BLOCKED,
            start_xy=None if self.pose is None else (self.pose.x, self.pose.y),
            goal_xy=self.goal_xy,
            planner=self._planner,
            make_planner=self.params.make_planner,
            geometry=self.geometry,
            live_version=self._live_version,
            plan_version=self._plan_version,
            tried_version=self._tried_version,
            generation=self._generation,
            peers=self.peers,
            priority=self.priority,
            grow_m=self.params.live.robot_radius_m + self.params.live.margin_m,
            yielding=self.state == NavState.YIELDING,
            peer_cells=self._peer_cells,
            yield_xy=self.yield_xy if self.state == NavState.YIELDING else None,
            plan_age_s=now - self._planned_at,
            peer_states=self._peer_states,
            held=bool(self.held_by),
            previous_free=None if self.live_view is None else self.live_view.free,
        )
        return WorldWork(offer, job)

    def _reaction_horizon(self, t_capture: float, now: float) -> float:
        """How far ahead of ``t_capture`` what moves must be foreseen (see
        :meth:`world_job`): the frame's age, the command's delay, a frame, a reaction."""
        frame_s = 0.0 if self._last_capture is None else max(0.0, t_capture - self._last_capture)
        horizon = (now - t_capture) + self.command_delay_s + min(frame_s, 0.5)
        return horizon + self.params.reaction_s

    def world_abandoned(self) -> None:
        """The job :meth:`world_job` handed out will not finish (it raised)."""
        self._world_busy = False
        self._job_out_at = None

    def world_finished(self, result: WorldResult, now: float) -> None:
        """Take a :class:`WorldJob`'s result: the live view, and the re-solved field or
        its absence (BLOCKED; a way again: NAVIGATING). A result for a map, goal or plan
        since replaced is dropped; the wait limit is checked either way."""
        self._world_busy = False
        if self._job_out_at is not None:
            # How late a job's result lands: at once to a longer lag, slowly to a shorter.
            lag = max(0.0, now - self._job_out_at)
            self.world_lag_s = lag if lag > self.world_lag_s else 0.9 * self.world_lag_s + 0.1 * lag
            self._job_out_at = None
        job = result.job
        if job.live is not self.live:
            return  # a new map replaced the live world meanwhile
        self.live_view = result.view
        self._live_version = result.live_version
        self._peer_cells = result.peer_cells
        self._peer_states = result.peer_states
        if result.replanned:
            self.replans += 1
            self.replan_log.append((now, result.replan_ms))
        event = result.event
        if event is not None and job.generation == self._generation and self.state in LIVE_STATES:
            self._tried_version = result.live_version
            self._take_world_event(event, result, now)
        wait = self.params.blocked_wait_s
        expired = self.blocked_since is not None and now - self.blocked_since >= wait
        if expired and self._fire(Event.WAIT_EXPIRED):
            self.last_error = GoalUnreachable(
                f"no way to the goal has opened for {wait:g} s "
                "(blocked_wait_s); set the goal again to retry"
            )

    def _take_world_event(self, event: Event, result: WorldResult, now: float) -> None:
        """What a re-solve's event changes: the plan followed and where it leads (always),
        then the state, by the table (which ignores a way that is still clear, a block
        that goes on, and a yield under way)."""
        if event == Event.YIELD:
            self._plan_version = NO_PLAN  # no way to the goal: retried as things move
            self.yield_xy = result.yield_xy
            self.yielding_to = result.yielding_to
            if result.plan is not None:
                self.plan = result.plan
                self._yield_plan = result.plan
                self._generation += 1
            if self._fire(Event.YIELD):
                self.blocked_since = None
                self.last_error = None
        elif event == Event.PATH_CLEAR:
            self._plan_version = result.live_version
            self.plan = result.plan
            self._planned_at = now
            self.yield_xy = None
            self.yielding_to = ()
            if self._fire(Event.PATH_CLEAR):
                self.blocked_since = None
                self.last_error = None
        else:
            self._plan_version = NO_PLAN
            if self._fire(Event.PATH_BLOCKED):
                self.yield_xy = None
                self.yielding_to = ()
                self.last_error = result.error
                self.blocked_since = now

    def live_status(self) -> LiveStatus | None:
        """The live world as the status shows it (None: a frozen world)."""
        view = self.live_view
        if self.params.live is None:
            return None
        ms = sorted(m for _t, m in self.replan_log)
        recent = (
            [t for t, _m in self.replan_log if t > self.replan_log[-1][0] - RATE_WINDOW_S]
            if ms
            else []
        )
        method = getattr(self._planner, "replan_method", None)
        return LiveStatus(
            replans=self.replans,
            replans_per_s=len(recent) / RATE_WINDOW_S,
            replan_ms=None
            if not ms
            else ReplanTimes(
                p50=ms[len(ms) // 2], p95=ms[min(len(ms) - 1, int(0.95 * len(ms)))], max=ms[-1]
            ),
            replan_method=method,
            world_lag_s=self.world_lag_s,
            blocked_since=self.blocked_since,
            yield_point=None if self.yield_xy is None else list(self.yield_xy),
            yielding_to=list(self.yielding_to),
            held_by=list(self.held_by),
            obstacle_cells=0 if view is None else int(view.obstacles.sum()),
            blocked_cells=0 if view is None else int(view.blocked.sum()),
            movers=[]
            if view is None
            else [
                Mover(id=t.id, x=t.x, y=t.y, vx=t.vx, vy=t.vy, radius_m=t.radius_m)
                for t in view.tracks
            ],
        )

    def _yield(self, t_capture: float, now: float) -> Twist:
        """To the place out of the way (``yield_xy``), then still until a way opens."""
        assert self.pose is not None and self.yield_xy is not None
        gx, gy = self.yield_xy
        there = math.hypot(self.pose.x - gx, self.pose.y - gy) <= self.params.goal_tolerance_m
        if there or self.plan is None or self.plan is not self._yield_plan:
            return STOP
        return self._steer(t_capture, now)

    def _drive(self, t_capture: float, now: float) -> Twist:
        assert self.pose is not None and self.plan is not None
        gx, gy = self.plan.goal_xy
        if math.hypot(self.pose.x - gx, self.pose.y - gy) <= self.params.goal_tolerance_m:
            self._fire(Event.ARRIVED)
            return STOP
        return self._steer(t_capture, now)

    def _steer(self, t_capture: float, now: float) -> Twist:
        assert self.pose is not None and self.plan is not None
        if not self.ugv_synced:
            return STOP  # it would refuse the command; a stop keeps the prediction true
        pose = (self.pose.x, self.pose.y, self.pose.theta)
        if self.gsm is not None:
            pose = self.gsm.prepare(pose, t_capture, now)
        self.last_output = self.controller.compute(pose, self.plan)
        twist = self.last_output.twist
        if self.gsm is not None:
            twist = self.gsm.scaled(twist)
        if self.peers and self.params.peer_guard:
            seen = (self.pose.x, self.pose.y, self.pose.theta)
            radius = self.params.live.robot_radius_m if self.params.live is not None else 0.10
            horizon = self._reaction_horizon(t_capture, now)
            command = (twist.linear_x, twist.angular_z)
            self.held_by = closing_in(seen, command, radius, self.peers, horizon)
            if self.held_by:
                return STOP  # on_frame records the stop for the predictor
        if self.gsm is not None:
            self.gsm.preprocessor.record(now, twist)
        return twist
