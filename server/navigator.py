"""The Navigator: a sans-I/O state machine from camera frames to velocity commands.

Everything that changes the navigation state lives in this module, in the transition
table below, the way h11 keeps its whole state machine in one place: a reader who wants
to know when the UGV moves, stops or gives up reads this table and nothing else.

Calling contract (the I/O shell or the virtual-time harness drives it):

* ``set_goal(xy)``: the state becomes PLANNING. Then call :meth:`next_job`; when it
  returns a :class:`PlanJob`, run ``job.run()`` wherever suits (the server runs it off
  its event loop) and hand the result to :meth:`plan_finished`.
* ``on_frame(image, seq, t_capture)``: returns the :class:`Command` to send for that
  frame. The UGV is held still (zero command) in every state but NAVIGATING.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass
from enum import StrEnum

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
from server.errors import InvalidTransition, UGVLinkDown
from server.errors import LinkTooSlow as LinkTooSlow  # the session imports it from here
from server.planning.hpf import HarmonicPlanner
from server.planning.interfaces import Plan, Planner
from server.vision.localize import PoseEstimate, UGVNotFound, localize
from server.vision.obstacles import ObstacleMap, obstacle_map_from_frame
from shared.errors import GoalUnreachable, IspaceError
from shared.geometry import GridGeometry

PlannerFactory = Callable[[npt.NDArray[np.bool_], GridGeometry], Planner]


class NavState(StrEnum):
    IDLE = "idle"
    PLANNING = "planning"
    NAVIGATING = "navigating"
    ARRIVED = "arrived"
    UNREACHABLE = "unreachable"
    UGV_LOST = "ugv_lost"
    LINK_TOO_SLOW = "link_too_slow"


# A run is under way in these states (a lost UGV's run resumes when it is seen again,
# and one whose link is too slow when the link is fast enough again).
ACTIVE_STATES = frozenset(
    {NavState.PLANNING, NavState.NAVIGATING, NavState.UGV_LOST, NavState.LINK_TOO_SLOW}
)


class Event(StrEnum):
    GOAL_SET = "goal_set"
    PLAN_READY = "plan_ready"
    PLAN_UNREACHABLE = "plan_unreachable"
    ARRIVED = "arrived"
    UGV_LOST = "ugv_lost"
    UGV_FOUND = "ugv_found"
    LINK_TOO_SLOW = "link_too_slow"
    LINK_FAST = "link_fast"
    CANCEL = "cancel"


S, E = NavState, Event
TRANSITIONS: dict[tuple[NavState, Event], NavState] = {
    (S.IDLE, E.GOAL_SET): S.PLANNING,
    (S.PLANNING, E.GOAL_SET): S.PLANNING,
    (S.PLANNING, E.PLAN_READY): S.NAVIGATING,
    (S.PLANNING, E.PLAN_UNREACHABLE): S.UNREACHABLE,
    (S.NAVIGATING, E.ARRIVED): S.ARRIVED,
    (S.NAVIGATING, E.UGV_LOST): S.UGV_LOST,
    (S.UGV_LOST, E.UGV_FOUND): S.NAVIGATING,
    (S.NAVIGATING, E.LINK_TOO_SLOW): S.LINK_TOO_SLOW,
    (S.LINK_TOO_SLOW, E.LINK_FAST): S.NAVIGATING,
    (S.LINK_TOO_SLOW, E.UGV_LOST): S.UGV_LOST,
    (S.LINK_TOO_SLOW, E.GOAL_SET): S.PLANNING,
    (S.NAVIGATING, E.GOAL_SET): S.PLANNING,
    (S.UGV_LOST, E.GOAL_SET): S.PLANNING,
    (S.ARRIVED, E.GOAL_SET): S.PLANNING,
    (S.UNREACHABLE, E.GOAL_SET): S.PLANNING,
    **{(state, E.CANCEL): S.IDLE for state in NavState},
}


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
            return PlanResult(self, planner, planner.plan(self.start_xy, self.goal_xy), None)
        except IspaceError as err:
            return PlanResult(self, planner, None, err)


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


class Navigator:
    """Frames and goals in, commands out; see the module docstring for the contract."""

    def __init__(
        self,
        geometry: GridGeometry,
        controller: Controller | None = None,
        params: NavigatorParams | None = None,
        gsm: GainScheduler | None = None,
    ) -> None:
        self.geometry = geometry
        self.controller = controller or QuadraticCurveController()
        self.gsm = gsm
        self.params = params or NavigatorParams()
        self.state = NavState.IDLE
        self.obstacles: ObstacleMap | None = None
        self.goal_xy: tuple[float, float] | None = None
        self.plan: Plan | None = None
        self.pose: PoseEstimate | None = None
        self.last_output: ControlOutput | None = None
        self.last_error: IspaceError | None = None
        self._planner: Planner | None = None
        self._job_issued = False
        self.link_up = True  # whether commands reach the UGV (see on_link_down)
        self.link_too_slow: LinkTooSlow | None = None  # see on_link_too_slow

    # -- the one place where state changes -----------------------------------------
    def _fire(self, event: Event) -> None:
        try:
            self.state = TRANSITIONS[(self.state, event)]
        except KeyError:
            raise InvalidTransition(f"event {event} in state {self.state}") from None

    # -- inputs ---------------------------------------------------------------------
    def set_obstacle_map(self, obstacles: ObstacleMap) -> None:
        """Use this map (e.g. from an uploaded empty-workspace image) from now on."""
        if obstacles.free.shape != (self.geometry.height, self.geometry.width):
            raise ValueError("obstacle map does not match the camera geometry")
        self.obstacles = obstacles
        self._planner = None

    def set_goal(self, goal_xy: tuple[float, float]) -> None:
        self.goal_xy = goal_xy
        self.plan = None
        self.last_error = None
        self._job_issued = False
        self._fire(Event.GOAL_SET)

    def cancel(self) -> None:
        self.goal_xy = None
        self.plan = None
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
        """The UGV's command link dropped. Its own watchdog stops it; here a run pauses
        as lost, and goes on once the link is back and the UGV is seen again."""
        self.link_up = False
        if self.state in (NavState.NAVIGATING, NavState.LINK_TOO_SLOW):
            self.last_error = UGVLinkDown("the UGV's command link dropped; waiting for it")
            self._fire(Event.UGV_LOST)

    def on_link_up(self) -> None:
        self.link_up = True
        if isinstance(self.last_error, UGVLinkDown):
            self.last_error = None

    def on_link_too_slow(self, err: LinkTooSlow) -> None:
        """The UGV refuses our commands as too old. It stands still (it executes
        nothing it refuses); here a run pauses, saying why, until :meth:`on_link_fast`."""
        self.link_too_slow = err
        if self.state in (NavState.NAVIGATING, NavState.LINK_TOO_SLOW):
            self.last_error = err
            if self.state == NavState.NAVIGATING:
                self._fire(Event.LINK_TOO_SLOW)

    def on_link_fast(self) -> None:
        """The UGV accepts our commands again: a paused run goes on."""
        self.link_too_slow = None
        if isinstance(self.last_error, LinkTooSlow):
            self.last_error = None
        if self.state == NavState.LINK_TOO_SLOW:
            self._fire(Event.LINK_FAST)

    def on_frames_stopped(self) -> None:
        """The camera has gone quiet: a UGV we cannot see is a UGV we must not drive."""
        if self.state in (NavState.NAVIGATING, NavState.LINK_TOO_SLOW):
            self._fire(Event.UGV_LOST)

    def on_frame(
        self,
        image: npt.NDArray[np.uint8],
        seq: int,
        t_capture: float,
        now: float | None = None,
        source: int = 0,
    ) -> Command | None:
        """Localize, update the state, and return the command for this frame.

        ``now`` is when the frame is processed (default: its capture time); ``source``
        tells cameras (or one camera's connections) apart. With the Gain Scheduler
        Middleware a stale or out-of-order frame is discarded: None, send nothing.
        """
        now = t_capture if now is None else now
        if self.gsm is not None:
            if not self.gsm.preprocessor.accept(seq, t_capture, source):
                return None
            self.gsm.on_frame_latency(now - t_capture)
        hint = (self.pose.row, self.pose.col) if self.pose is not None else None
        try:
            self.pose = localize(image, self.geometry, hint=hint)
            found = True
        except UGVNotFound as err:
            found = False
            self.last_error = err
        if self.obstacles is None:
            self.obstacles = obstacle_map_from_frame(image, self.geometry)
        twist = STOP
        if self.state == NavState.UGV_LOST and found and self.link_up:
            self._fire(Event.UGV_FOUND)
        if self.state == NavState.NAVIGATING and self.link_too_slow is not None:
            self.last_error = self.link_too_slow
            self._fire(Event.LINK_TOO_SLOW)
        if self.state in (NavState.NAVIGATING, NavState.LINK_TOO_SLOW):
            if not found or not self.link_up:
                self._fire(Event.UGV_LOST)
            elif self.state == NavState.NAVIGATING:
                twist = self._drive(t_capture, now)
        gain = 1.0
        if self.gsm is not None:
            if twist is STOP:
                self.gsm.preprocessor.record(now, STOP)
            gain = self.gsm.gain
        return Command(seq, t_capture, twist.linear_x, twist.angular_z, self.state, gain)

    def _drive(self, t_capture: float, now: float) -> Twist:
        assert self.pose is not None and self.plan is not None
        gx, gy = self.plan.goal_xy
        if math.hypot(self.pose.x - gx, self.pose.y - gy) <= self.params.goal_tolerance_m:
            self._fire(Event.ARRIVED)
            return STOP
        pose = (self.pose.x, self.pose.y, self.pose.theta)
        if self.gsm is not None:
            pose = self.gsm.prepare(pose, t_capture, now)
        self.last_output = self.controller.compute(pose, self.plan)
        if self.gsm is None:
            return self.last_output.twist
        return self.gsm.scale(self.last_output.twist, now)
