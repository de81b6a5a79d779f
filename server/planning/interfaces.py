"""What a planner offers the controller, as Nav2's nav2_core does: interfaces only.

A planner turns a start and a goal (world meters) into a :class:`Plan`, or raises one of
GoalOutOfBounds, GoalOccupied or GoalUnreachable. A plan gives the reference point that
the path-tracking controller steers to, and the ideal reference path used for scoring.
A :class:`FieldPlan` also has a guidance field over the whole map (the HPF's): a
direction at every cell, not only along one path.
"""

from __future__ import annotations

from typing import Protocol, runtime_checkable

import numpy as np
import numpy.typing as npt

Point = tuple[float, float]


class Plan(Protocol):
    """Guidance toward one goal."""

    @property
    def goal_xy(self) -> Point: ...

    @property
    def step_m(self) -> float:
        """Length of one look-ahead step (G_D of eq. 8), meters."""
        ...

    def reference_point(self, x: float, y: float, steps: int) -> Point:
        """The point ``steps`` look-ahead steps (delta-L) ahead of (x, y), in meters."""
        ...

    def reference_path(self) -> npt.NDArray[np.float64]:
        """The ideal path from the start to the goal, an (N, 2) array of (x, y) meters."""
        ...


class GuidanceField(Protocol):
    """Directions on the pixel grid, toward one goal."""

    @property
    def directions(self) -> npt.NDArray[np.float64]:
        """The unit guidance vector (drow, dcol) at every cell centre, shape (H, W, 2);
        (0, 0) where the field gives no direction (obstacles, cells cut off)."""
        ...


@runtime_checkable
class FieldPlan(Plan, Protocol):
    """A plan that guides by a field over the whole map, such as the HPF's
    (``isinstance(plan, FieldPlan)`` tells one from a path-only plan)."""

    @property
    def field(self) -> GuidanceField: ...


class Planner(Protocol):
    """Makes plans on one map."""

    name: str

    def plan(self, start_xy: Point, goal_xy: Point) -> Plan: ...
