"""What the server runs: live fields on a grid coarser than the camera's.

:class:`LiveField` pools the live map to :data:`FIELD_CELL_M` cells and solves it with
:class:`~server.planning.live.solver.LiveFieldSolver` to :data:`LIVE_TOLERANCE`.
:class:`~server.planning.hpf.HarmonicPlanner` re-solves through it: this module imports
hpf, never the other way, and gives hpf the class when it is first imported
(:func:`~server.planning.hpf.provide_live_fields`).
"""

from __future__ import annotations

import numpy as np

from server.planning.hpf import BoolGrid, Cell, HarmonicField, HPFParams, provide_live_fields
from server.planning.live.solver import LiveFieldSolver
from shared.geometry import GridGeometry

FIELD_CELL_M = 0.025
"""The live field's cell. It is coarser than the camera's pixel (1.25 cm in the
reference setup): the robot's margin (0.13 m) is still 5 cells, the narrowest way a
scenario leaves (0.26 m) is 10, and a re-solve costs about a quarter as much."""
LIVE_TOLERANCE = 1e-4
"""The live field's relative harmonic residual at every cell. With the reachable set
exact and no local maximum but the goal (both checked on every field), that is what
guidance needs; tighter costs a third more time for no change in any streamline."""


def field_factor(resolution_m: float, cell_m: float = FIELD_CELL_M) -> int:
    """How many camera pixels a side of one live-field cell spans (at least 1)."""
    return max(1, int(cell_m / resolution_m + 1e-9))


def pool_free(free: BoolGrid, k: int) -> BoolGrid:
    """A map ``k`` times coarser: a cell is free only when all its k x k pixels are.

    Rows are dropped from the top and columns from the right when the sides do not
    divide, so that the coarse grid keeps the world frame's origin (bottom-left).
    """
    if k == 1:
        return free
    h, w = free.shape
    top = h % k
    trimmed = free[top:, : w - w % k]
    return np.asarray(trimmed.reshape(h // k, k, w // k, k).all(axis=(1, 3)), dtype=bool)


class LiveField:
    """Live fields on a grid :func:`field_factor` times coarser than the camera's: the
    map is pooled conservatively (:func:`pool_free`) and solved by
    :class:`LiveFieldSolver`, to :data:`LIVE_TOLERANCE`.

    The start's and the goal's cells are free on the coarse grid whenever their pixels
    are on the live map: pooling only ever shrinks free space, and it must not shut in
    a UGV or its goal that stand a pixel from an obstacle's margin.
    """

    def __init__(
        self, static_free: BoolGrid, geometry: GridGeometry, params: HPFParams | None = None
    ) -> None:
        self.k = field_factor(geometry.resolution_m)
        self.fine = geometry
        h, w = static_free.shape
        self.geometry = GridGeometry(h // self.k, w // self.k, geometry.resolution_m * self.k)
        self.solver = LiveFieldSolver(
            pool_free(static_free, self.k), params, tolerance=LIVE_TOLERANCE
        )

    @property
    def last_method(self) -> str:
        return f"{self.solver.last_method}@{self.geometry.width}x{self.geometry.height}"

    def coarse_cell(self, xy: tuple[float, float]) -> Cell:
        return self.geometry.cell_of(*self.geometry.world_to_pixel(*xy))

    def field(
        self, free: BoolGrid, goal_xy: tuple[float, float], start_xy: tuple[float, float]
    ) -> HarmonicField:
        """The field toward ``goal_xy`` on the live map ``free`` (camera pixels), on the
        coarse grid; the caller has checked that the goal's pixel is free."""
        coarse = pool_free(free, self.k)
        if self.k > 1:
            for xy in (goal_xy, start_xy):
                fine = self.fine.cell_of(*self.fine.world_to_pixel(*xy))
                cell = self.coarse_cell(xy)
                if free[fine] and self.geometry.contains_pixel(*cell):
                    coarse[cell] = True
        return self.solver.field(coarse, self.coarse_cell(goal_xy))


def compile_kernels() -> None:
    """Compile the solver's kernels now (numba caches them on disk): the first live
    re-solve of a process would otherwise wait for the compiler, seconds on a cold
    cache, with a UGV driving."""
    free = np.ones((24, 32), dtype=bool)
    solver = LiveFieldSolver(free)
    live = free.copy()
    live[6:14, 10:14] = False
    solver.field(live, (20, 28))
    solver.field(free, (20, 28))


provide_live_fields(LiveField)
