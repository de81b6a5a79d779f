"""The earlier iSpace planner, as a baseline: a fast-marching path, tracked point by point.

Before the HPF, iSpace computed the whole reference path before the UGV moved: the
arrival time from the goal over the configuration space (Sethian's fast marching, here
scikit-fmm), descended from the start into N path points. Each control cycle then
searched all N points for the one nearest the UGV and took the reference point a set
distance further along (paper II.B). That search is the N checks per cycle the paper
sets against the HPF's delta-L additions; :class:`FastMarchingPlan` counts both kinds
of work so that experiments can report them.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import skfmm

from server.planning.goal_check import goal_cell, map_cell
from server.planning.hpf import GUIDANCE_STEP_M
from shared.errors import (
    GoalUnreachable,
)
from shared.geometry import GridGeometry

BoolGrid = npt.NDArray[np.bool_]
Point = tuple[float, float]

# 8-neighbour moves for the descent; diagonal ones may not cut a blocked corner.
_MOVES = ((0, 1), (0, -1), (1, 0), (-1, 0), (1, 1), (1, -1), (-1, 1), (-1, -1))


def arrival_time(free: BoolGrid, goal: tuple[int, int]) -> npt.NDArray[np.float64]:
    """Travel time (in pixels at unit speed) from the goal to each free cell; inf elsewhere."""
    phi = np.ones(free.shape)
    phi[goal] = -1.0
    masked = np.ma.MaskedArray(phi, mask=~free)
    t = skfmm.distance(masked, dx=1.0)
    out = np.full(free.shape, np.inf)
    values = np.ma.filled(t, np.inf)
    reached = ~np.ma.getmaskarray(t) & free
    out[reached] = np.abs(values[reached])
    out[goal] = 0.0
    return out


def _gradient(time_map: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
    """Gradient of the arrival time at each cell, (d/drow, d/dcol); one-sided at walls."""
    finite = np.isfinite(time_map)
    t = np.where(finite, time_map, 0.0)
    grads = []
    for axis in (0, 1):
        fwd = np.roll(t, -1, axis) - t
        bwd = t - np.roll(t, 1, axis)
        ok_f = np.roll(finite, -1, axis)
        ok_b = np.roll(finite, 1, axis)
        # np.roll wraps around: nothing lies beyond the grid's edges.
        if axis == 0:
            ok_f[-1, :] = False
            ok_b[0, :] = False
        else:
            ok_f[:, -1] = False
            ok_b[:, 0] = False
        g = np.where(ok_f & ok_b, (fwd + bwd) / 2, np.where(ok_f, fwd, np.where(ok_b, bwd, 0.0)))
        grads.append(np.where(finite, g, 0.0))
    return np.stack(grads, axis=-1)


def descend(
    time_map: npt.NDArray[np.float64], start: tuple[int, int], step: float = 0.5
) -> npt.NDArray[np.float64]:
    """The path from ``start`` down the arrival time's gradient to the goal, (row, col).

    Steps of ``step`` pixels along the bilinearly interpolated gradient; where that would
    enter a blocked cell or fails to descend, a step to the lowest neighbouring cell.
    """
    h, w = time_map.shape
    grad = _gradient(time_map)
    finite = np.isfinite(time_map)
    p = np.array(start, dtype=np.float64)
    points = [p.copy()]
    for _ in range(8 * h * w):
        cell = (int(round(p[0])), int(round(p[1])))
        if time_map[cell] <= 1.0:
            break
        r0, c0 = int(np.floor(p[0])), int(np.floor(p[1]))
        fr, fc = p[0] - r0, p[1] - c0
        g = np.zeros(2)
        for dr, dc, wt in (
            (0, 0, (1 - fr) * (1 - fc)),
            (0, 1, (1 - fr) * fc),
            (1, 0, fr * (1 - fc)),
            (1, 1, fr * fc),
        ):
            rr, cc = r0 + dr, c0 + dc
            if 0 <= rr < h and 0 <= cc < w and finite[rr, cc]:
                g += wt * grad[rr, cc]
        norm = float(np.hypot(*g))
        q = p - step * g / norm if norm > 1e-12 else p
        q_cell = (int(round(q[0])), int(round(q[1])))
        inside = 0 <= q_cell[0] < h and 0 <= q_cell[1] < w
        if norm > 1e-12 and inside and finite[q_cell] and time_map[q_cell] <= time_map[cell] + 0.5:
            p = q
        else:
            best, best_t = cell, time_map[cell]
            for dr, dc in _MOVES:
                r2, c2 = cell[0] + dr, cell[1] + dc
                if not (0 <= r2 < h and 0 <= c2 < w) or not finite[r2, c2]:
                    continue
                if dr and dc and not (finite[r2, cell[1]] and finite[cell[0], c2]):
                    continue
                if time_map[r2, c2] < best_t:
                    best, best_t = (r2, c2), time_map[r2, c2]
            if best == cell:
                break  # cannot happen in an arrival time; never loop
            p = np.array(best, dtype=np.float64)
        points.append(p.copy())
    goal = np.unravel_index(int(np.argmin(np.where(finite, time_map, np.inf))), time_map.shape)
    points.append(np.array(goal, dtype=np.float64))
    return np.array(points)


def resample(points: npt.NDArray[np.float64], spacing: float) -> npt.NDArray[np.float64]:
    """A polyline re-sampled at equal arc-length ``spacing``."""
    if len(points) < 2:
        return points.copy()
    seg = np.hypot(*np.diff(points, axis=0).T)
    s = np.concatenate(([0.0], np.cumsum(seg)))
    targets = np.arange(0.0, s[-1], spacing)
    targets = np.append(targets, s[-1])
    return np.column_stack([np.interp(targets, s, points[:, k]) for k in range(2)])


@dataclass(eq=False)
class FastMarchingPlan:
    """A precomputed path tracked by nearest-point search (implements ``Plan``)."""

    path: npt.NDArray[np.float64]  # (N, 2) world meters, equally spaced
    spacing_m: float
    step_m: float
    work: list[int] = field(default_factory=lambda: [0, 0])  # [calls, distance checks]

    @property
    def goal_xy(self) -> Point:
        return float(self.path[-1, 0]), float(self.path[-1, 1])

    def reference_point(self, x: float, y: float, steps: int) -> Point:
        """The path point ``steps`` look-ahead steps beyond the one nearest (x, y)."""
        d2 = (self.path[:, 0] - x) ** 2 + (self.path[:, 1] - y) ** 2  # N checks
        self.work[0] += 1
        self.work[1] += len(self.path)
        nearest = int(np.argmin(d2))
        ahead = round(steps * self.step_m / self.spacing_m)
        k = min(nearest + ahead, len(self.path) - 1)
        return float(self.path[k, 0]), float(self.path[k, 1])

    def reference_path(self) -> npt.NDArray[np.float64]:
        return self.path


class FastMarchingPlanner:
    """Plans by fast marching on a configuration-space map (implements ``Planner``)."""

    name = "fm"

    def __init__(self, free: BoolGrid, geometry: GridGeometry, step_m: float = GUIDANCE_STEP_M):
        if free.shape != (geometry.height, geometry.width):
            raise ValueError(f"map {free.shape} does not match the geometry")
        self.free = free
        self.geometry = geometry
        self.step_m = max(step_m, geometry.resolution_m)

    def plan(self, start_xy: Point, goal_xy: Point) -> FastMarchingPlan:
        goal = goal_cell(self.free, self.geometry, goal_xy)
        start = map_cell(self.geometry, start_xy, "start")
        times = arrival_time(self.free, goal)
        if not math.isfinite(times[start]):
            if self.free[start]:
                raise GoalUnreachable(
                    f"goal ({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) m cannot be reached from "
                    f"({start_xy[0]:.3f}, {start_xy[1]:.3f}) m: a barrier separates them"
                )
            start = self._nearest_reached(times, start)
        cells = descend(times, start)
        world = self.geometry.pixels_to_world(cells)
        spacing = self.geometry.resolution_m
        return FastMarchingPlan(resample(world, spacing), spacing, self.step_m)

    def _nearest_reached(
        self, times: npt.NDArray[np.float64], cell: tuple[int, int]
    ) -> tuple[int, int]:
        # The UGV seen inside a margin: start the path from the nearest cell with a time.
        cells = np.argwhere(np.isfinite(times))
        k = int(np.argmin(((cells - np.array(cell)) ** 2).sum(axis=1)))
        return int(cells[k, 0]), int(cells[k, 1])
