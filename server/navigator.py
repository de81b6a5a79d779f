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

import numpy as np
import numpy.typing as npt

from server.control.gsm import GainScheduler
from server.control.quadratic import (
    STOP,
    Controller,
    ControlOutput,
    QuadraticCurveController,
    Twist,
)
from server.errors import LinkTooSlow, PoseJumped, UGVLinkDown
from server.fleet import Peer, Priority, closing_in
from server.link import LinkState
from server.nav_states import (
    LIVE_STATES,
    Command,
    Event,
    NavigatorParams,
    NavState,
    step,
)
from server.nav_states import PlannerFactory as PlannerFactory
from server.plan_job import PlanJob, PlanResult
from server.planning.interfaces import Plan, Planner
from server.pose_gate import PoseGate
from server.status import LiveStatus
from server.vision.live import LiveObstacles, LiveView
from server.vision.localize import PoseEstimate, UGVNotFound, localize
from server.vision.obstacles import Disc, ObstacleMap, obstacle_map_from_frame
from server.world import FrameOffer, LiveWorld, WorldResult, WorldWork
from shared.errors import GoalUnreachable, IspaceError
from shared.geometry import GridGeometry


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
        gate: PoseGate | None = None,
    ) -> None:
        """``link`` is the Session's record of the command link, which this Navigator
        reads and never writes; ``planner`` one already made for the map (the runtime
        factorizes the field once, at upload, for every UGV); ``priority`` the UGV's in
        its fleet; ``pose`` where the UGV was last seen (a new map on the same grid);
        ``gate`` the Session's pose gate, which it asks of each detection."""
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
        self.gate = gate if gate is not None else PoseGate(self.params.pose_gate)
        self.last_output: ControlOutput | None = None
        self.last_error: IspaceError | None = None
        self._planner: Planner | None = planner
        self._job_issued = False
        # The live world: what each frame shows beyond the empty workspace.
        self.world = LiveWorld()
        self.blocked_since: float | None = None
        self._found = False  # whether the last frame showed the UGV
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

    # What the live world shows (read-only here; the record is ``world``'s).
    @property
    def live(self) -> LiveObstacles | None:
        return self.world.live

    @property
    def live_view(self) -> LiveView | None:
        return self.world.view

    @property
    def replans(self) -> int:
        return self.world.replans

    @property
    def replan_log(self) -> deque[tuple[float, float]]:
        return self.world.replan_log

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
        if self.params.live is not None and live is None and background is not None:
            live = LiveObstacles(background, obstacles, self.params.live)
        self.world = LiveWorld(live if self.params.live is not None else None)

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
            self.world.plan_made_on_static()  # so the next frame replans if need be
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

    def on_frames_stopped(self, silent_s: float | None = None) -> None:
        """The camera has gone quiet: a UGV we cannot see is a UGV we must not drive."""
        if self._fire(Event.UGV_LOST):
            quiet = "" if silent_s is None else f" for {silent_s:.1f} s"
            self.last_error = UGVNotFound(
                f"no camera frame{quiet}: a UGV that is not seen is not driven; it goes "
                "on when frames come again"
            )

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
            detected = seen if seen is not None else localize(image, self.geometry, hint=hint)
            found = True
        except UGVNotFound as err:
            found = False
            self.last_error = err
        if found:
            refusal = self.gate.check(detected.x, detected.y, detected.theta, t_capture)
            if refusal is not None and not refusal.lost:
                # One odd detection: nothing is sent, so the UGV goes on with the last
                # command a moment (its watchdog bounds that) rather than jerk to a stop.
                return None
            if refusal is not None:
                found = False
                self.last_error = refusal.error
            else:
                self.pose = detected
                if isinstance(self.last_error, PoseJumped | UGVNotFound):
                    self.last_error = None  # seen again, where it can be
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
                self.world = LiveWorld(
                    LiveObstacles(
                        image,
                        self.obstacles,
                        self.params.live,
                        background_ugvs=() if disc is None else (disc,),
                    )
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
        live = self.world.live
        if live is None:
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
        offer = FrameOffer(live, image, t_capture, tuple(discs))
        follow = self._found and self.state in LIVE_STATES
        job = self.world.job(
            t_capture,
            now,
            self._reaction_horizon(t_capture, now),
            follow=follow and self.goal_xy is not None and self.pose is not None,
            blocked=self.state == NavState.BLOCKED,
            start_xy=None if self.pose is None else (self.pose.x, self.pose.y),
            goal_xy=self.goal_xy,
            planner=self._planner,
            make_planner=self.params.make_planner,
            geometry=self.geometry,
            generation=self._generation,
            peers=self.peers,
            priority=self.priority,
            grow_m=self.params.live.robot_radius_m + self.params.live.margin_m,
            yielding=self.state == NavState.YIELDING,
            yield_xy=self.yield_xy if self.state == NavState.YIELDING else None,
            held=bool(self.held_by),
        )
        return WorldWork(offer, job)

    def _reaction_horizon(self, t_capture: float, now: float) -> float:
        """How far ahead of ``t_capture`` what moves must be foreseen (see
        :meth:`world_job`): the frame's age, the command's delay, a frame, a reaction."""
        last = self.world.last_capture
        frame_s = 0.0 if last is None else max(0.0, t_capture - last)
        horizon = (now - t_capture) + self.command_delay_s + min(frame_s, 0.5)
        return horizon + self.params.reaction_s

    def world_abandoned(self) -> None:
        """The job :meth:`world_job` handed out will not finish (it raised)."""
        self.world.abandoned()

    def world_finished(self, result: WorldResult, now: float) -> None:
        """Take a :class:`WorldJob`'s result: the live view, and the re-solved field or
        its absence (BLOCKED; a way again: NAVIGATING). A result for a map, goal or plan
        since replaced is dropped; the wait limit is checked either way."""
        if not self.world.landed(result, now):
            return  # a new map replaced the live world meanwhile
        event = result.event
        current = result.job.generation == self._generation and self.state in LIVE_STATES
        if event is not None and current:
            self.world.tried(result.live_version)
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
            self.world.way_lost()  # no way to the goal: retried as things move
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
            self.world.way_found(result.live_version, now)
            self.plan = result.plan
            self.yield_xy = None
            self.yielding_to = ()
            if self._fire(Event.PATH_CLEAR):
                self.blocked_since = None
                self.last_error = None
        else:
            self.world.way_lost()
            if self._fire(Event.PATH_BLOCKED):
                self.yield_xy = None
                self.yielding_to = ()
                self.last_error = result.error
                self.blocked_since = now

    def live_status(self) -> LiveStatus | None:
        """The live world as the status shows it (None: a frozen world)."""
        if self.params.live is None:
            return None
        return self.world.status(
            self._planner, self.blocked_since, self.yield_xy, self.yielding_to, self.held_by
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
