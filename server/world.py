"""The live world's work for one UGV and one frame, and the policy that turns what the
frame shows into an event: re-solve the field or keep it, follow the new way, stop
(no way: PATH_BLOCKED), or get out of a higher-priority UGV's way (YIELD).

Pure but for the live model and the planner's warm start, which a :class:`WorldJob`
changes: the shell runs every offer and job on the one thread that owns them (the
server's world worker). The Navigator hands the work out (``world_job``) and takes the
result (``world_finished``), firing the result's event through its table.
"""

from __future__ import annotations

import math
import time
from collections import deque
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from server.fleet import Peer, Priority, keep_out, peer_block, reachable, yield_point
from server.nav_states import Event, PlannerFactory
from server.planning.interfaces import Plan, Planner
from server.status import LiveStatus, Mover, ReplanTimes
from server.vision.live import LiveObstacles, LiveView
from server.vision.obstacles import Disc
from shared.errors import GoalOccupied, GoalUnreachable, IspaceError
from shared.geometry import GridGeometry

BoolGrid = npt.NDArray[np.bool_]
PEER_REPLAN_S = 0.2  # a plan is kept this long while only other UGVs move (see WorldJob)
STATIC_MAP = -1  # the live-map version of a plan made on the static map
NO_PLAN = -2  # ... of a plan that no longer holds (the last replan found no way)


@runtime_checkable
class LivePlanner(Protocol):
    """A planner that re-solves on a changed map fast (the HPF's); any other planner is
    rebuilt on the live map instead."""

    def replan(
        self, free: BoolGrid, start_xy: tuple[float, float], goal_xy: tuple[float, float]
    ) -> Plan: ...


@dataclass(frozen=True)
class FrameOffer:
    """A frame for the live model (:meth:`LiveObstacles.offer`), with the UGV discs to
    mask in it: run before the frame's :class:`WorldJob`, on the same thread."""

    live: LiveObstacles
    image: npt.NDArray[np.uint8]
    t_capture: float
    discs: tuple[Disc, ...]

    def run(self) -> None:
        self.live.offer(self.image, self.t_capture, self.discs)


@dataclass(frozen=True)
class WorldWork:
    """A frame's live-world work (:meth:`Navigator.world_job`): run ``offer``, then
    ``job``, in that order, on the thread that owns the live model."""

    offer: FrameOffer | None
    job: WorldJob | None


@dataclass(frozen=True)
class WorldJob:
    """One frame's live-world work (:meth:`Navigator.world_job`): the newest frame
    offered to the live model, and a re-solved field if the live map calls for one.
    Pure but for the live model (a fleet's Navigators share it) and the planner's warm
    start: it runs on the thread that owns them (see :meth:`Navigator.world_job`)."""

    live: LiveObstacles
    t_capture: float
    horizon_s: float
    follow: bool  # whether a run is under way that the live map steers
    blocked: bool
    start_xy: tuple[float, float] | None
    goal_xy: tuple[float, float] | None
    planner: Planner | None
    make_planner: PlannerFactory
    geometry: GridGeometry
    live_version: int
    plan_version: int
    tried_version: int
    generation: int
    # The fleet (server.fleet): the other UGVs, this UGV's priority, its radius plus
    # margin, whether it is yielding, and the cells the others blocked last time.
    peers: tuple[Peer, ...] = ()
    priority: Priority = ()
    grow_m: float = 0.13
    yielding: bool = False
    peer_cells: BoolGrid | None = None
    yield_xy: tuple[float, float] | None = None  # where it waits now, kept while clear
    plan_age_s: float = math.inf  # since the plan being followed was made
    # (id, under way, waiting) of the peers last time
    peer_states: tuple[tuple[str, bool, bool], ...] = ()
    held: bool = False  # the guard held this frame's command: the plan drives into a peer
    previous_free: BoolGrid | None = None  # the free space of this UGV's last view

    def run(self) -> WorldResult:
        view = self.live.newest_view(self.horizon_s)
        assert view is not None  # the job's own frame was offered
        # Changed since this UGV's last view (the model's own flag is since anyone's).
        last = self.live.static.free if self.previous_free is None else self.previous_free
        view = replace(view, changed=not np.array_equal(view.free, last))
        cells = None
        if self.peers:
            # Swept further by the time a plan may be kept while only the peers move.
            horizon = self.horizon_s + PEER_REPLAN_S
            cells = peer_block(
                self.peers, self.geometry, horizon, self.grow_m, self.start_xy, self.goal_xy
            )
        before = self.peer_cells
        states = tuple((p.ugv_id, p.active, p.waiting) for p in self.peers)
        # A peer that stops being under way (it arrived) or starts waiting changes what
        # yields to what, even where its cells stay the same: the others look again.
        moved = (
            (cells is None) != (before is None)
            or (cells is not None and before is not None and not np.array_equal(cells, before))
            or states != self.peer_states
        )
        version = self.live_version + 1 if view.changed or moved else self.live_version
        free = view.free if cells is None else view.free & ~cells
        higher = tuple(p for p in self.peers if p.active and p.priority < self.priority)
        waited_for = tuple(p for p in higher if p.waiting)
        if self.blocked or self.yielding:
            retry = self.tried_version != version  # something moved: perhaps a way opened
        else:
            # A plan on the static map holds while nothing live is in view, and no
            # higher-priority UGV waits for a way that it may cut.
            retry = self.plan_version != version and (
                self.plan_version != STATIC_MAP
                or bool(view.blocked.any())
                or (cells is not None and bool(cells.any()))
                or bool(waited_for)
            )
            if retry and not view.changed and self.plan_age_s < PEER_REPLAN_S and not self.held:
                # Only the other UGVs moved, and they are swept ahead by this much more:
                # the plan holds that long (a fleet's re-solves would otherwise fill the
                # world's thread many times over).
                retry = self.plan_version == NO_PLAN
        if not (self.follow and retry):
            return WorldResult(self, view, version, peer_cells=cells, peer_states=states)
        assert self.start_xy is not None and self.goal_xy is not None
        t0 = time.perf_counter()
        avoid = keep_out(higher, self.geometry, self.grow_m) if higher else None
        if self.yielding and avoid is not None:
            # Back on the way only along a way that keeps clear of those yielded to.
            plan, error = self._plan(free & ~avoid, self.goal_xy)
        elif waited_for:
            # A higher-priority UGV waits for a way: its way is reserved (server.fleet).
            plan, error = self._plan(
                free & ~keep_out(waited_for, self.geometry, self.grow_m), self.goal_xy
            )
        else:
            plan, error = self._plan(free, self.goal_xy)
        stuck_by_peers = plan is None and (
            self.yielding
            or bool(waited_for)
            or reachable(view.free, self.geometry, self.start_xy, self.goal_xy)
        )
        if stuck_by_peers and avoid is not None:
            target = self.yield_xy
            if target is None or not _clear(free & ~avoid, self.geometry, target):
                target = yield_point(free, self.geometry, self.start_xy, avoid)
            if target is not None:
                near = math.dist(target, self.start_xy) <= 2 * self.geometry.resolution_m
                way = None if near else self._plan(free, target)[0]
                ms = 1000 * (time.perf_counter() - t0)
                if near or way is not None:
                    return WorldResult(
                        self,
                        view,
                        version,
                        True,
                        way,
                        error,
                        ms,
                        cells,
                        target,
                        tuple(p.ugv_id for p in higher),
                        states,
                        _ideal(way),
                    )
        ms = 1000 * (time.perf_counter() - t0)
        return WorldResult(
            self,
            view,
            version,
            True,
            plan,
            error,
            ms,
            cells,
            peer_states=states,
            reference=_ideal(plan),
        )

    def _plan(
        self, free: BoolGrid, goal_xy: tuple[float, float]
    ) -> tuple[Plan | None, IspaceError | None]:
        assert self.start_xy is not None
        try:
            if isinstance(self.planner, LivePlanner):
                plan = self.planner.replan(free, self.start_xy, goal_xy)
            else:
                plan = self.make_planner(free, self.geometry).plan(self.start_xy, goal_xy)
        except (GoalUnreachable, GoalOccupied) as err:
            return None, err
        prepare = getattr(plan, "prepare", None)
        if prepare is not None:
            prepare()  # here, on the world's thread, not in the next frame's command
        return plan, None


def _ideal(plan: Plan | None) -> npt.NDArray[np.float64] | None:
    """A new plan's ideal path, traced here (off the event loop) when the plan is made,
    so that no reader of the status ever traces one."""
    return None if plan is None else plan.reference_path()


def _clear(free: BoolGrid, geometry: GridGeometry, xy: tuple[float, float]) -> bool:
    row, col = geometry.world_to_pixel(*xy)
    r, c = int(round(row)), int(round(col))
    return 0 <= r < free.shape[0] and 0 <= c < free.shape[1] and bool(free[r, c])


@dataclass(frozen=True)
class WorldResult:
    job: WorldJob
    view: LiveView
    live_version: int
    replanned: bool = False
    plan: Plan | None = None
    error: IspaceError | None = None  # why there is no way now (with replanned and no plan)
    replan_ms: float = 0.0
    peer_cells: BoolGrid | None = None  # the cells the other UGVs blocked
    # Set when the UGV is to yield: where to wait (``plan`` leads there; None: it is
    # there already), and to whom.
    yield_xy: tuple[float, float] | None = None
    yielding_to: tuple[str, ...] = ()
    peer_states: tuple[tuple[str, bool, bool], ...] = ()
    reference: npt.NDArray[np.float64] | None = None  # the ideal path of ``plan``

    @property
    def event(self) -> Event | None:
        """What the re-solve found, as the Navigator's event: a place to yield at, a
        way to the goal, or none; None when the field was kept (no re-solve)."""
        if not self.replanned:
            return None
        if self.yield_xy is not None:
            return Event.YIELD
        return Event.PATH_CLEAR if self.plan is not None else Event.PATH_BLOCKED


REPLAN_LOG = 512  # re-solve times kept for the status's percentiles
RATE_WINDOW_S = 5.0  # replans per second are counted over this


class LiveWorld:
    """One Navigator's record of its live world: the model it shares with the fleet,
    the newest view, which live map its plan was made on, the job out, and the log of
    re-solves. The Navigator owns it, and it decides nothing: the policy is the job's
    (:meth:`WorldJob.run`), the state the Navigator's table."""

    def __init__(self, live: LiveObstacles | None = None) -> None:
        self.live = live
        self.view: LiveView | None = None
        self.replans = 0
        self.replan_log: deque[tuple[float, float]] = deque(maxlen=REPLAN_LOG)  # (now, ms)
        # Which live map the plan was made on: each change of the live map is a new
        # version; STATIC_MAP is the map of the upload or the first frame alone.
        self.live_version = 0
        self.plan_version = STATIC_MAP
        self.tried_version = STATIC_MAP  # the live map the last replan was tried on
        self.busy = False  # a WorldJob is out
        self.job_out_at: float | None = None  # when it was handed out
        self.lag_s = 0.0  # how late re-solves land, smoothed (see landed)
        self.last_capture: float | None = None  # of the frame of the last job
        self.planned_at = -math.inf  # when the live world last made the plan
        self.peer_cells: BoolGrid | None = None
        self.peer_states: tuple[tuple[str, bool, bool], ...] = ()

    def job(
        self,
        t_capture: float,
        now: float,
        horizon_s: float,
        *,
        follow: bool,
        blocked: bool,
        start_xy: tuple[float, float] | None,
        goal_xy: tuple[float, float] | None,
        planner: Planner | None,
        make_planner: PlannerFactory,
        geometry: GridGeometry,
        generation: int,
        peers: tuple[Peer, ...],
        priority: Priority,
        grow_m: float,
        yielding: bool,
        yield_xy: tuple[float, float] | None,
        held: bool,
    ) -> WorldJob | None:
        """The frame's job, from the Navigator's part (the keywords) and this record's;
        None while the previous job is out (newest wins). Its re-solve steers commands
        until the next one lands, so movers are swept that much further too (nothing,
        when re-solves keep up with the frames)."""
        if self.busy or self.live is None:
            return None
        self.busy = True
        self.last_capture = t_capture
        self.job_out_at = now
        return WorldJob(
            live=self.live,
            t_capture=t_capture,
            horizon_s=horizon_s + self.lag_s,
            follow=follow,
            blocked=blocked,
            start_xy=start_xy,
            goal_xy=goal_xy,
            planner=planner,
            make_planner=make_planner,
            geometry=geometry,
            live_version=self.live_version,
            plan_version=self.plan_version,
            tried_version=self.tried_version,
            generation=generation,
            peers=peers,
            priority=priority,
            grow_m=grow_m,
            yielding=yielding,
            peer_cells=self.peer_cells,
            yield_xy=yield_xy,
            plan_age_s=now - self.planned_at,
            peer_states=self.peer_states,
            held=held,
            previous_free=None if self.view is None else self.view.free,
        )

    # Which live map the plan followed was made on, as the Navigator takes events.
    def plan_made_on_static(self) -> None:
        self.plan_version = STATIC_MAP

    def way_found(self, live_version: int, now: float) -> None:
        self.plan_version = live_version
        self.planned_at = now

    def way_lost(self) -> None:
        self.plan_version = NO_PLAN

    def tried(self, live_version: int) -> None:
        self.tried_version = live_version

    def abandoned(self) -> None:
        """The job handed out will not finish (it raised)."""
        self.busy = False
        self.job_out_at = None

    def landed(self, result: WorldResult, now: float) -> bool:
        """Take what a job saw; False for a job of a live model since replaced (a new
        map), whose result is dropped."""
        self.busy = False
        if self.job_out_at is not None:
            # How late a job's result lands: at once to a longer lag, slowly to a shorter.
            lag = max(0.0, now - self.job_out_at)
            self.lag_s = lag if lag > self.lag_s else 0.9 * self.lag_s + 0.1 * lag
            self.job_out_at = None
        if result.job.live is not self.live:
            return False
        self.view = result.view
        self.live_version = result.live_version
        self.peer_cells = result.peer_cells
        self.peer_states = result.peer_states
        if result.replanned:
            self.replans += 1
            self.replan_log.append((now, result.replan_ms))
        return True

    def status(
        self,
        planner: Planner | None,
        blocked_since: float | None,
        yield_xy: tuple[float, float] | None,
        yielding_to: tuple[str, ...],
        held_by: tuple[str, ...],
    ) -> LiveStatus:
        """The live world as the status shows it."""
        view = self.view
        ms = sorted(m for _t, m in self.replan_log)
        recent = (
            [t for t, _m in self.replan_log if t > self.replan_log[-1][0] - RATE_WINDOW_S]
            if ms
            else []
        )
        return LiveStatus(
            replans=self.replans,
            replans_per_s=len(recent) / RATE_WINDOW_S,
            replan_ms=None
            if not ms
            else ReplanTimes(
                p50=ms[len(ms) // 2], p95=ms[min(len(ms) - 1, int(0.95 * len(ms)))], max=ms[-1]
            ),
            replan_method=getattr(planner, "replan_method", None),
            world_lag_s=self.lag_s,
            blocked_since=blocked_since,
            yield_point=None if yield_xy is None else list(yield_xy),
            yielding_to=list(yielding_to),
            held_by=list(held_by),
            obstacle_cells=0 if view is None else int(view.obstacles.sum()),
            blocked_cells=0 if view is None else int(view.blocked.sum()),
            movers=[]
            if view is None
            else [
                Mover(id=t.id, x=t.x, y=t.y, vx=t.vx, vy=t.vy, radius_m=t.radius_m)
                for t in view.tracks
            ],
        )
