"""A goal's planning request: pure, and run wherever suits (the server's world worker,
which owns the planner's caches; the simulation at once)."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from server.nav_states import PlannerFactory
from server.planning.interfaces import Plan, Planner
from shared.errors import IspaceError
from shared.geometry import GridGeometry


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
