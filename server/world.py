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
from collections.abc import Callable
from dataclasses import dataclass, replace
from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

from server.fleet import Peer, Priority, keep_out, peer_block, reachable, yield_point
from server.nav_states import Event
from server.planning.interfaces import Plan, Planner
from server.vision.live import LiveObstacles, LiveView
from server.vision.obstacles import Disc
from shared.errors import GoalOccupied, GoalUnreachable, IspaceError
from shared.geometry import GridGeometry

PlannerFactory = Callable[[npt.NDArray[np.bool_], GridGeometry], Planner]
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
