"""Where a start or a goal may lie: one rule for every planner and for the API, so a goal
the API accepts is one the planner accepts too."""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

from shared.errors import GoalOccupied, GoalOutOfBounds, StartOutOfBounds
from shared.geometry import GridGeometry

Cell = tuple[int, int]


def map_cell(
    geometry: GridGeometry, xy: tuple[float, float], what: Literal["goal", "start"]
) -> Cell:
    """The grid cell holding ``xy`` (meters), or GoalOutOfBounds / StartOutOfBounds.

    The map is closed, [0, width] x [0, height] as the API's document states it: a point
    on its edge is in the edge's cell. (A cell's square is half-open, so the far edges,
    x = width and y = 0, would otherwise fall just outside the last cell.)"""
    x, y = xy
    w, h = geometry.size_m
    if not (0.0 <= x <= w and 0.0 <= y <= h):
        error = GoalOutOfBounds if what == "goal" else StartOutOfBounds
        raise error(f"{what} ({x:.3f}, {y:.3f}) m is off the {w:.2f} x {h:.2f} m map")
    row, col = geometry.cell_of(*geometry.world_to_pixel(x, y))
    return min(max(row, 0), geometry.height - 1), min(max(col, 0), geometry.width - 1)


def goal_cell(
    free: npt.NDArray[np.bool_], geometry: GridGeometry, goal_xy: tuple[float, float]
) -> Cell:
    """The goal's cell on a map of free cells; GoalOutOfBounds or GoalOccupied if there is
    no going there (whether it can be *reached* is the planner's to say)."""
    cell = map_cell(geometry, goal_xy, "goal")
    if not free[cell]:
        raise GoalOccupied(
            f"goal ({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) m is inside an obstacle or its "
            "safety margin (the edge of the map counts as a wall: the UGV must stay in "
            "the camera's view); pick a point farther from obstacles"
        )
    return cell
