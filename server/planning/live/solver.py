"""The live solver: harmonic fields on a map that changes every frame, never flat.

Refactorizing the live map each frame costs what a cold
:class:`~server.planning.hpf.LaplaceMap` costs, so :class:`LiveFieldSolver` iterates
instead, on a *relative* problem:

* the unknown is w = u / s, where s is a field already known on nearly the same map:
  the previous frame's field, or for a new goal the static map's field (one solve with
  the static map's factorization, cached per goal). Divided by s, a cell's equation
  reads ``4 w_c - sum_n (s_n / s_c) w_n = 0``: neighbour ratios of moderate size, and
  w of order one however deep u is. So every number the iteration touches is an
  ordinary double, and log u = log s + log w is as deep as it needs to be: the field is
  never flat (DESIGN.md section 5), without the rescaled re-solves of the direct path;
* the iteration is geometric multigrid, V(2, 2) cycles: Gauss-Seidel smoothing,
  bilinear interpolation of the correction *in u* (where smoothing leaves the error
  smooth), Galerkin coarse operators (which follow obstacles of any shape), all
  written in the relative unknowns. A coarse node does not interpolate to cells
  whose u differs from its own by more than e^3 (the far side of a thin wall, a gap
  almost shut), which keeps corrections relative; a few local sweeps around the cells
  that changed since the previous frame come first
  (:mod:`server.planning.live.multigrid`);
* it stops on the relative residual of every cell, ``|r_c| / (4 w_c)``, the quantity
  ``tests/fields.relative_harmonic_residual`` measures;
* a field that misses the tolerance within its iteration budget, or that has a local
  maximum, is discarded and the map is solved exactly (``LaplaceMap``): the guarantee
  holds on every map, and ``last_method`` says which path a call took.

The solver takes three strategies, each defaulting to the chosen one: how a frame's
multigrid cycle is built (:class:`CycleFactory`, default the geometric V-cycle), an
optional :class:`Accelerator` around the cycle (default none: plain cycles) and where
the scale s comes from (:class:`Start`, default :func:`warm_start`). The candidates
measured and not chosen (aggregation with a K-cycle, GCR, the static field as the
scale every frame) are in bench/live_variants.py, for ``python -m bench.replan
--alternatives``.
"""

from __future__ import annotations

from typing import Protocol

import cv2
import numpy as np

from server.planning.hpf import (
    BoolGrid,
    Cell,
    FloatGrid,
    HarmonicField,
    HPFParams,
    LaplaceMap,
)
from server.planning.live.kernels import (
    NEG_INF,
    FloatArray,
    RelativeSystem,
    apply_operator,
    fill_scale,
    fine_system,
    has_false_maximum,
    relative_residual,
    smooth,
)
from server.planning.live.multigrid import GeometricVCycles
from shared.errors import NoFreeSpace

_LOCAL_WORK = 4.0  # sweeps of the whole map spent relaxing around the change first
_MARGIN = 6  # cells around the changed ones that the local relaxation covers
_WARM_GOALS = 32  # warm starts kept: a fleet of 16, each with a goal and a waiting place


class Cycle(Protocol):
    """One multigrid cycle on the fine level of a relative system."""

    def cycle(self, x: FloatArray, rhs: FloatArray) -> None:
        """Move ``x`` toward the solution of A x = rhs, in place."""
        ...


class CycleFactory(Protocol):
    """Builds each frame's cycle from its relative system."""

    @property
    def name(self) -> str:
        """How ``last_method`` names it (``warm-<name>``)."""
        ...

    def __call__(self, system: RelativeSystem) -> Cycle | None:
        """The cycle, or None when it cannot be built (the map is then solved directly)."""
        ...


class Accelerator(Protocol):
    """Drives the cycle to the tolerance in place of plain cycles (:func:`v_cycles`)."""

    def __call__(
        self,
        system: RelativeSystem,
        cycle: Cycle,
        x: FloatArray,
        rhs: FloatArray,
        tolerance: float,
        max_iterations: int,
    ) -> int | None:
        """Improve ``x`` in place until every cell's relative residual (recomputed from
        scratch) is at most ``tolerance``: the iterations it took, or None when
        ``max_iterations`` did not get there."""
        ...


class Start(Protocol):
    """Where the scale s of a frame comes from."""

    def __call__(
        self, previous: HarmonicField | None, static: HarmonicField
    ) -> tuple[str, FloatGrid]:
        """(the name ``last_method`` gives the start, log s) from the last field toward
        the same goal (None for a new goal) and the static map's field."""
        ...


def warm_start(previous: HarmonicField | None, static: HarmonicField) -> tuple[str, FloatGrid]:
    """The previous frame's field, or for a new goal the static map's: the change from
    one frame to the next is small, so the previous field is an excellent start."""
    if previous is not None:
        return "warm", previous.log_u
    return "static", static.log_u


def v_cycles(
    system: RelativeSystem,
    cycle: Cycle,
    x: FloatArray,
    rhs: FloatArray,
    tolerance: float,
    max_iterations: int,
) -> int | None:
    """Plain cycles, the residual checked from scratch before each (an :class:`Accelerator`)."""
    act, diag, coef, _ls, _h, w = system
    r = np.empty(x.size)
    for it in range(max_iterations + 1):
        apply_operator(act, diag, coef, x, w, r)
        np.subtract(rhs, r, out=r)
        if relative_residual(act, diag, r, x) <= tolerance:
            return it
        if it < max_iterations:
            cycle.cycle(x, rhs)
    return None


class LiveFieldSolver:
    """Harmonic fields (log u) on live maps, re-solved every camera frame.

    Method: multigrid on the relative unknown w = u / s, where s is the previous
    frame's field (or, for a new goal, the static map's field from its factorization):
    local Gauss-Seidel around the cells that changed, then geometric multigrid V-cycles
    (bilinear in u, Galerkin). Why: a field's values span hundreds
    of decades, and in w every number the iteration touches is of order one, so
    log u = log s + log w is as deep as it needs to be and never flat; the change from
    one frame to the next is small, so the previous field is an excellent start; and
    the coarse levels are Galerkin products, so they follow any obstacle without
    geometry code. (The module docstring has more.)

    Guarantee: a returned field has, at every reachable cell but the goal, a relative
    harmonic residual ``|sum of neighbour u / u - 4| / 4`` below ``tolerance``, the
    reachable set of the live map, and no local maximum but the goal. When the
    iteration cannot show that within ``max_iterations``, the map is solved exactly by
    :class:`~server.planning.hpf.LaplaceMap` instead (``last_method == "direct"``).

    ``multigrid``, ``accelerate`` and ``start`` are the strategies of the module
    docstring; only the bench passes others than the defaults.
    """

    def __init__(
        self,
        static_free: BoolGrid,
        params: HPFParams | None = None,
        *,
        tolerance: float = 1e-7,
        max_iterations: int = 30,
        multigrid: CycleFactory | None = None,
        accelerate: Accelerator | None = None,
        start: Start = warm_start,
    ) -> None:
        self.params = params or HPFParams()
        self.static = LaplaceMap(static_free, self.params)
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        self.multigrid: CycleFactory = multigrid or GeometricVCycles()
        self.accelerate: Accelerator = accelerate or v_cycles
        self.start = start
        self.last_method = "none"
        self.last_iterations = 0
        self._static_fields: dict[Cell, HarmonicField] = {}
        # The last field toward each goal, newest last: the warm start of the next. Per
        # goal, because a fleet's UGVs (and a yielding UGV's waiting place) share the
        # planner of one map while they head for different goals.
        self._previous: dict[Cell, HarmonicField] = {}

    @property
    def shape(self) -> tuple[int, int]:
        return self.static.shape

    def static_field(self, goal: Cell) -> HarmonicField:
        """The field of the static map toward ``goal`` (exact; cached per goal)."""
        if goal not in self._static_fields:
            if len(self._static_fields) >= 8:
                self._static_fields.clear()
            self._static_fields[goal] = self.static.field(goal)
        return self._static_fields[goal]

    def field(self, free: BoolGrid, goal: tuple[int, int]) -> HarmonicField:
        """The field toward ``goal`` on the live map ``free``; errors as LaplaceMap.field."""
        free = np.ascontiguousarray(free, dtype=bool)
        if free.shape != self.shape:
            raise ValueError(f"live map {free.shape} does not match the static {self.shape}")
        if not free.any():
            raise NoFreeSpace("the map has no free cell: nothing can be planned")
        cell = LaplaceMap.check_goal(_GoalCheck(free), goal)  # type: ignore[arg-type]
        result = self._iterate(free, cell)
        if result is None:
            result = LaplaceMap(free, self.params).field(cell)
            self.last_method = "direct"
        self._previous.pop(cell, None)
        self._previous[cell] = result
        while len(self._previous) > _WARM_GOALS:
            del self._previous[next(iter(self._previous))]
        return result

    def _iterate(self, free: BoolGrid, goal: Cell) -> HarmonicField | None:
        """The multigrid field, or None where it cannot be shown accurate."""
        self.last_iterations = 0
        if not self.static.free[goal]:
            return None  # no static field to start from; rare (the goal was blocked)
        static = self.static_field(goal)
        guide = static.log_u
        how, start = self.start(self._previous.get(goal), static)
        h, w = self.shape
        _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
        reach = np.asarray(labels) == labels[goal]
        unknown = np.zeros((h + 2, w + 2), dtype=np.int8)
        unknown[1:-1, 1:-1] = reach
        unknown[goal[0] + 1, goal[1] + 1] = 0
        act = unknown.ravel()
        ls = np.full((h + 2, w + 2), NEG_INF)
        ls[1:-1, 1:-1] = np.where(reach, start, NEG_INF)
        ls[goal[0] + 1, goal[1] + 1] = 0.0
        padded_guide = np.full((h + 2, w + 2), NEG_INF)
        padded_guide[1:-1, 1:-1] = guide
        log_s = ls.ravel()
        stride = w + 2
        fill_scale(log_s, padded_guide.ravel(), act, stride)
        diag, coef, rhs = fine_system(log_s, act, (goal[0] + 1) * stride + goal[1] + 1, stride)
        if np.isnan(diag[0]):
            return None
        x = act.astype(np.float64)
        changed = np.isfinite(start) != reach
        if changed.any():
            rows, cols = np.nonzero(changed)
            window = (
                max(1, int(rows.min()) + 1 - _MARGIN),
                min(h, int(rows.max()) + 1 + _MARGIN),
                max(1, int(cols.min()) + 1 - _MARGIN),
                min(w, int(cols.max()) + 1 + _MARGIN),
            )
            area = (window[1] - window[0] + 1) * (window[3] - window[2] + 1)
            sweeps = max(1, min(40, int(_LOCAL_WORK * h * w / area)))
            smooth(act, diag, coef, x, rhs, w, window, sweeps, False)
        system = RelativeSystem(act, diag, coef, log_s, h, w)
        cycle = self.multigrid(system)
        if cycle is None:
            return None
        iterations = self.accelerate(system, cycle, x, rhs, self.tolerance, self.max_iterations)
        self.last_iterations = self.max_iterations if iterations is None else iterations
        if iterations is None:
            return None
        with np.errstate(divide="ignore", invalid="ignore"):
            log_u = np.where(act == 1, log_s + np.log(x), NEG_INF).reshape(h + 2, w + 2)
        log_u = np.ascontiguousarray(log_u[1:-1, 1:-1])
        log_u[goal] = 0.0
        if has_false_maximum(log_u, goal[0], goal[1]):
            return None
        self.last_method = f"{how}-{self.multigrid.name}"
        return HarmonicField(free, goal, log_u, 1)


class _GoalCheck:
    """What LaplaceMap.check_goal reads of a map (``shape`` and ``free``), so that the
    live solver raises exactly its errors without factorizing anything."""

    def __init__(self, free: BoolGrid) -> None:
        self.free = free
        self.shape = (int(free.shape[0]), int(free.shape[1]))
