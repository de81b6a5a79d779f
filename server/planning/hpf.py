"""The harmonic potential field of paper equation (5), held in log space.

The paper's phi is 1 on obstacles and 0 at the goal. We solve for u = 1 - phi instead
(0 on obstacles and outside the map, 1 at the goal) and store log u, because u falls
below the smallest double in corridors and cluttered rooms (DESIGN.md section 5).

How it is solved, exactly and fast:

1. Once per map, the Dirichlet Laplacian over all free cells is factorized
   (:class:`LaplaceMap`). A goal changes only one cell, so each goal then costs one pair
   of triangular solves: the Green's function g = A^-1 e_goal is harmonic everywhere but
   at the goal, and u = g / g[goal] is the Dirichlet solution with u = 1 at the goal.
2. Where u has fallen below ``deep_threshold``, the region is re-solved alone with the
   values around it as its Dirichlet boundary, rescaled so that they are of order one.
   For a linear problem that is exact, and it repeats until every reachable cell holds
   a normal double. The scales are added back in log space.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from dataclasses import field as dataclass_field
from functools import cached_property
from typing import Protocol

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from server.planning import guidance as g
from server.planning.goal_check import goal_cell, map_cell
from server.planning.laplace import CellIndex, Factorization, laplacian
from shared.errors import (
    GoalOccupied,
    GoalOutOfBounds,
    GoalUnreachable,
    NoFreeSpace,
    SolverFailed,
)
from shared.geometry import GridGeometry

BoolGrid = npt.NDArray[np.bool_]
FloatGrid = npt.NDArray[np.float64]
Cell = tuple[int, int]
Point = tuple[float, float]


class HPFParams(BaseModel):
    """Parameters of the harmonic field solver.

    ``deep_threshold``: cells whose u (relative to the values that bound their region)
    falls below this are re-solved at a new scale. It sits far above the smallest normal
    double (2.2e-308), so that no solve ever works in subnormal numbers.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    deep_threshold: float = Field(1e-200, ge=1e-290, le=1e-3)


@dataclass(frozen=True, eq=False)
class HarmonicField:
    """A solved field: ``log_u`` is ln u, -inf where u = 0 (blocked or unreachable)."""

    free: BoolGrid
    goal: Cell
    log_u: FloatGrid
    levels: int = 1  # how many solves at different scales it took

    @property
    def shape(self) -> tuple[int, int]:
        h, w = self.free.shape
        return int(h), int(w)

    @property
    def reachable(self) -> BoolGrid:
        """Free cells connected to the goal."""
        return np.isfinite(self.log_u)

    @cached_property
    def directions(self) -> FloatGrid:
        """Unit guidance vectors V (eq. 6) at every cell centre, shape (H, W, 2)."""
        return g.cell_directions(self.log_u, self.goal[0], self.goal[1])

    def direction(self, row: float, col: float) -> tuple[float, float]:
        """V (eq. 6) at a sub-pixel position, as (drow, dcol); (0, 0) where unreachable."""
        return g.direction_at(self.directions, self.log_u, float(row), float(col))

    def reference_point(self, row: float, col: float, steps: int) -> tuple[float, float]:
        """The point reached after ``steps`` (delta-L) iterations of eq. (7), step 1 px."""
        if steps < 0:
            raise ValueError("steps must be non-negative")
        return g.reference_point(self.directions, self.log_u, float(row), float(col), steps, 1.0)

    def streamline(self, row: float, col: float, max_steps: int | None = None) -> Streamline:
        """The delta-L = 1 path from a position toward the goal, in pixels."""
        limit = max_steps if max_steps is not None else self.default_max_steps
        code, path = g.trace(
            self.directions, self.log_u, self.goal[0], self.goal[1], float(row), float(col), limit
        )
        return Streamline(int(code) == g.REACHED, _OUTCOMES[int(code)], path)

    @property
    def default_max_steps(self) -> int:
        # Generous: a streamline is never longer than a few times the reachable area.
        return 4 * int(self.reachable.sum()) + 1000

    def outcomes(self, starts: npt.NDArray[np.int64]) -> list[str]:
        """Outcome name for the streamline from each start cell (an (N, 2) array)."""
        codes = g.trace_outcomes(
            self.directions,
            self.log_u,
            self.goal[0],
            self.goal[1],
            np.ascontiguousarray(starts, dtype=np.int64).reshape(-1, 2),
            self.default_max_steps,
        )
        return [_OUTCOMES[int(k)] for k in codes]


_OUTCOMES = {
    g.REACHED: "reached",
    g.STUCK: "stuck",
    g.TOO_LONG: "too_long",
    g.BLOCKED_START: "blocked_start",
}


@dataclass(frozen=True)
class Streamline:
    reached: bool
    outcome: str
    path: FloatGrid  # (N, 2) sub-pixel (row, col)


@dataclass(eq=False)
class LaplaceMap:
    """A grid map prepared for harmonic fields to any goal on it.

    Preparing numbers the free cells, labels their 4-connected components and factorizes
    the Laplacian; each :meth:`field` call then costs one solve (plus rescaled re-solves
    in very deep regions).
    """

    free: BoolGrid
    params: HPFParams = dataclass_field(default_factory=lambda: HPFParams())

    def __post_init__(self) -> None:
        self.free = np.ascontiguousarray(self.free, dtype=bool)
        if self.free.ndim != 2:
            raise ValueError(f"a map must be 2-D, got shape {self.free.shape}")
        if not self.free.any():
            raise NoFreeSpace("the map has no free cell: nothing can be planned")
        self.index = CellIndex.of(self.free)
        _, labels = cv2.connectedComponents(self.free.astype(np.uint8), connectivity=4)
        self.labels: npt.NDArray[np.int32] = np.asarray(labels, dtype=np.int32)
        self._factor = Factorization(laplacian(self.index))

    @property
    def shape(self) -> tuple[int, int]:
        return self.index.shape

    def check_goal(self, goal: Cell) -> Cell:
        """The goal as a cell, or GoalOutOfBounds / GoalOccupied."""
        r, c = int(goal[0]), int(goal[1])
        h, w = self.shape
        if not (0 <= r < h and 0 <= c < w):
            raise GoalOutOfBounds(f"goal ({r}, {c}) is outside the {h}x{w} map")
        if not self.free[r, c]:
            raise GoalOccupied(f"goal ({r}, {c}) is on a blocked cell (an obstacle or its margin)")
        return r, c

    def connected(self, a: Cell, b: Cell) -> bool:
        """Whether two free cells are 4-connected."""
        return bool(self.labels[a] == self.labels[b] and self.free[a] and self.free[b])

    def field(self, goal: Cell) -> HarmonicField:
        """Solve eq. (5) with u = 1 at ``goal``; log u is exact to about 1e-12 everywhere."""
        r, c = self.check_goal(goal)
        h, w = self.shape
        k = int(self.index.number[r * w + c])
        rhs = np.zeros(self.index.size)
        rhs[k] = 1.0
        green = self._factor.solve(rhs)
        u = green / green[k]
        reach = self.labels.ravel()[self.index.cells] == self.labels[r, c]
        u[~reach] = 0.0
        log_u = np.full(h * w, -np.inf)
        with np.errstate(divide="ignore"):
            log_u[self.index.cells] = np.log(u)
        deep = np.zeros(h * w, dtype=bool)
        deep[self.index.cells] = reach & (u < self.params.deep_threshold)
        levels = 1 + _rescaled_solves(self.index, log_u, deep, self.params.deep_threshold)
        return HarmonicField(self.free, (r, c), log_u.reshape(h, w), levels)


def _rescaled_solves(index: CellIndex, log_u: FloatGrid, deep: BoolGrid, threshold: float) -> int:
    """Re-solve the ``deep`` cells (flat mask) at new scales until none is left.

    Each round takes the deep region alone, with the accepted values around it as
    Dirichlet data scaled by exp(-log_scale), so they are of order one. Cells that come
    out at or above ``threshold`` are accepted; the rest form the next, deeper region.
    Returns the number of rounds. ``log_u`` and ``deep`` are updated in place.
    """
    rounds = 0
    while deep.any():
        rounds += 1
        sub = CellIndex.of(deep.reshape(index.shape))
        nbrs = index.neighbours(sub.cells)
        safe = [np.maximum(n, 0) for n in nbrs]
        bound = [
            (n >= 0) & ~deep[s] & np.isfinite(log_u[s]) for n, s in zip(nbrs, safe, strict=True)
        ]
        log_scale = max(
            float(log_u[n[b]].max(initial=-np.inf)) for n, b in zip(nbrs, bound, strict=True)
        )
        rhs = np.zeros(sub.size)
        for n, b in zip(nbrs, bound, strict=True):
            rhs[b] += np.exp(log_u[n[b]] - log_scale)
        u = Factorization(laplacian(sub)).solve(rhs)
        accepted = u >= threshold
        with np.errstate(divide="ignore"):
            values = np.log(u) + log_scale
        # Beside the largest boundary value (scaled to 1) u is at least 1/4, since a cell
        # holds the mean of its neighbours; so every round accepts something, and an
        # empty round can only mean broken numerics.
        if not accepted.any():
            raise SolverFailed(f"rescaled solve {rounds} accepted no cell of {sub.size}")
        log_u[sub.cells[accepted]] = values[accepted]
        deep[sub.cells[accepted]] = False
    return rounds


@dataclass(frozen=True, eq=False)
class HarmonicPlan:
    """A harmonic field seen in world meters: the region-to-point guidance of eqs. (6)-(7).

    Every point connected to the goal has a direction, so the controller needs no path;
    :meth:`reference_path` is the delta-L = 1 streamline, the paper's ideal path.
    """

    field: HarmonicField
    geometry: GridGeometry
    start_xy: Point
    step_px: float = 1.0  # G_D of eq. (8) in pixels: the length of one step of eq. (7)
    work: list[int] = dataclass_field(default_factory=lambda: [0, 0])  # [calls, additions]

    @property
    def goal_xy(self) -> Point:
        return self.geometry.pixel_to_world(*self.field.goal)

    @property
    def step_m(self) -> float:
        return self.step_px * self.geometry.resolution_m

    def direction(self, x: float, y: float) -> Point:
        """Unit guidance vector V (eq. 6) at (x, y) in the world frame; (0, 0) if none."""
        dr, dc = self.field.direction(*self.geometry.world_to_pixel(x, y))
        return dc, -dr  # rows grow downward, y grows upward

    def reference_point(self, x: float, y: float, steps: int) -> Point:
        """Eq. (7) iterated ``steps`` (delta-L) times from (x, y), each step G_D long.

        Counts its real-time work, ``steps`` vector additions (paper II.B).
        """
        self.work[0] += 1
        self.work[1] += steps
        row, col = self.geometry.world_to_pixel(x, y)
        r, c = g.reference_point(
            self.field.directions, self.field.log_u, row, col, steps, self.step_px
        )
        return self.geometry.pixel_to_world(r, c)

    def prepare(self) -> None:
        """Compute the guidance vectors now (they are otherwise made at the first
        command's look-ahead): a plan made off the frame path then costs it nothing."""
        _ = self.field.directions

    def reference_path(self) -> npt.NDArray[np.float64]:
        line = self.field.streamline(*self.geometry.world_to_pixel(*self.start_xy))
        return self.geometry.pixels_to_world(line.path)


GUIDANCE_STEP_M = 0.05
"""G_D: the length of one look-ahead step. With it, the paper's delta-L = 8 is its 0.4 m
look-ahead (Fig. 6 and Fig. 14 agree only so); never shorter than one pixel."""


class LiveFields(Protocol):
    """Fields re-solved on a live map every frame, on a grid of their own
    (:class:`server.planning.live.LiveField`)."""

    @property
    def geometry(self) -> GridGeometry:
        """The grid of the fields."""
        ...

    @property
    def last_method(self) -> str:
        """How the last field was solved, and on what grid."""
        ...

    def coarse_cell(self, xy: Point) -> Cell:
        """The cell of the fields' grid at (x, y) meters."""
        ...

    def field(self, free: BoolGrid, goal_xy: Point, start_xy: Point) -> HarmonicField:
        """The field toward ``goal_xy`` on the live map ``free`` (this map's pixels)."""
        ...


LiveFieldsFactory = Callable[[BoolGrid, GridGeometry, HPFParams], LiveFields]
_LIVE_FIELDS: list[LiveFieldsFactory] = []  # the one provide_live_fields gave


def provide_live_fields(factory: LiveFieldsFactory) -> None:
    """Make ``factory`` what every :class:`HarmonicPlanner` re-solves live maps with.

    :mod:`server.planning.live` builds on this module, so this module imports nothing
    of it (no import circle): the live package calls this when it is first imported,
    which wherever planners replan it is (``server.fleet`` imports it, and the server's
    and the simulation's loops import ``server.fleet``).
    """
    _LIVE_FIELDS[:] = [factory]


class HarmonicPlanner:
    """The HPF planner on one obstacle map: prepared once, then cheap for every goal."""

    name = "hpf"

    def __init__(
        self,
        free: BoolGrid,
        geometry: GridGeometry,
        params: HPFParams | None = None,
        step_m: float = GUIDANCE_STEP_M,
    ):
        self.step_px = max(1.0, step_m / geometry.resolution_m)
        if free.shape != (geometry.height, geometry.width):
            raise ValueError(f"map {free.shape} does not match the geometry")
        self.geometry = geometry
        self.params = params or HPFParams()
        self.laplace = LaplaceMap(free, self.params)
        self._live: LiveFields | None = None  # made at the first replan

    def plan(self, start_xy: Point, goal_xy: Point) -> HarmonicPlan:
        """The field toward ``goal_xy``; GoalUnreachable if a barrier cuts off the start.

        A start on a blocked cell (the UGV seen inside an obstacle's margin) is allowed:
        the robot is somewhere after all, and the nearest free cells guide it out.
        """
        goal = goal_cell(self.laplace.free, self.geometry, goal_xy)
        start = map_cell(self.geometry, start_xy, "start")
        field = self.laplace.field(goal)
        if self.laplace.free[start] and not field.reachable[start]:
            raise GoalUnreachable(
                f"goal ({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) m cannot be reached from "
                f"({start_xy[0]:.3f}, {start_xy[1]:.3f}) m: a barrier separates them"
            )
        return HarmonicPlan(field, self.geometry, start_xy, self.step_px)

    def prepare_live(self) -> LiveFields:
        """The live field's solver for this map (made once: it factors the coarser
        static map), so that the first re-solve of a run does not pay for it."""
        if self._live is None:
            if not _LIVE_FIELDS:
                raise RuntimeError("no live fields to re-solve with: import server.planning.live")
            self._live = _LIVE_FIELDS[0](self.laplace.free, self.geometry, self.params)
        return self._live

    def replan(self, free: BoolGrid, start_xy: Point, goal_xy: Point) -> HarmonicPlan:
        """The field toward ``goal_xy`` on a live map (this planner's map less what the
        camera sees arrive), re-solved at frame rate by
        :class:`~server.planning.live.LiveField` on a coarser grid.

        GoalOccupied when something stands on the goal, GoalUnreachable when the live
        obstacles cut the UGV off from it (both may pass: the world moves).
        """
        live = self.prepare_live()
        goal_cell(free, self.geometry, goal_xy)
        start = map_cell(self.geometry, start_xy, "start")
        field = live.field(free, goal_xy, start_xy)
        # A start inside a static obstacle's margin is allowed, as in plan(); one that
        # only the live obstacles cover is not: something is upon the UGV.
        if self.laplace.free[start] and not field.reachable[live.coarse_cell(start_xy)]:
            raise GoalUnreachable(
                f"goal ({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) m cannot be reached from "
                f"({start_xy[0]:.3f}, {start_xy[1]:.3f}) m now: something in the way blocks it"
            )
        step_px = max(1.0, self.step_px * self.geometry.resolution_m / live.geometry.resolution_m)
        return HarmonicPlan(field, live.geometry, start_xy, step_px)

    @property
    def replan_method(self) -> str | None:
        """How the last :meth:`replan` solved its field (None before the first)."""
        return None if self._live is None else self._live.last_method
