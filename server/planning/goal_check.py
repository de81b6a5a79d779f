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
    """The grid cell holding ``xy`` (meters), or GoalOutOfBounds / StartOutOfBounds."""
    row, col = geometry.world_to_pixel(*xy)
    if not geometry.contains_pixel(row, col):
        w, h = geometry.size_m
        error = GoalOutOfBounds if what == "goal" else StartOutOfBounds
        raise error(f"{what} ({xy[0]:.3f}, {xy[1]:.3f}) m is off the {w:.2f} x {h:.2f} m map")
    return geometry.cell_of(row, col)


def goal_cell(
    free: npt.NDArray[np.bool_], geometry: GridGeometry, goal_xy: tuple[float, float]
) -> Cell:
    """The goal's cell on a map of free cells; GoalOutOfBounds or GoalOccupied if there is
    no going there (whether it can be *reached* is the planner's to say)."""
    cell = map_cell(geometry, goal_xy, "goal")
    if not free[cell]:
        raise GoalOccupied(
            f"goal ({goal_xy[0]:.3f}, {goal_xy[1]:.3f}) m is inside an obstacle or its "
            "safety margin; pick a point farther from obstacles"
        )
    return cell
