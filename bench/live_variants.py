"""The live solver's candidates that were measured and not chosen, for bench.replan.

:class:`~server.planning.live.LiveFieldSolver` takes three strategies (see
:mod:`server.planning.live.solver`); production uses the defaults (warm start,
geometric V-cycles, no accelerator). These are the others ``python -m bench.replan
--alternatives`` times, each as the options it passes the solver:

- :data:`STATIC_SCALE`: the static field as the scale s every frame, not the previous
  frame's (:func:`static_start`);
- :data:`GCR`: GCR(6) on the fine level, preconditioned by one V-cycle (:func:`gcr`): a
  lower median, a higher p95 and more fallbacks;
- :data:`AGGREGATION`: 2 x 2 aggregation with a K-cycle (:class:`AggregationKCycles`).

The kernels they share with production (Gauss-Seidel, the operator, the relative
residual) are production's; only what is theirs alone is here.
"""

from __future__ import annotations

import math
from typing import TypedDict

import numba
import numpy as np

from server.planning.hpf import FloatGrid, HarmonicField
from server.planning.live.kernels import (
    NEG_INF,
    FloatArray,
    Int8Array,
    RelativeSystem,
    apply_operator,
    relative_residual,
    smooth,
)
from server.planning.live.multigrid import SWEEPS
from server.planning.live.solver import Accelerator, Cycle, CycleFactory, Start

_COARSEST_CELLS = 200  # the coarsest level has at most this many cells
_COARSEST_SWEEPS = 60
_RESTART = 6  # GCR directions kept before a restart


class SolverOptions(TypedDict, total=False):
    """The strategies a variant passes :class:`~server.planning.live.LiveFieldSolver`."""

    multigrid: CycleFactory
    accelerate: Accelerator
    start: Start


# ----------------------------------------------------------------------------- start


def static_start(previous: HarmonicField | None, static: HarmonicField) -> tuple[str, FloatGrid]:
    """The static map's field every frame (a :class:`~server.planning.live.solver.Start`)."""
    return "static", static.log_u


# ----------------------------------------------------------------------------- GCR


@numba.njit(cache=True, nogil=True)
def _dot(a: FloatArray, b: FloatArray) -> float:
    total = 0.0
    for i in range(a.size):
        total += a[i] * b[i]
    return total


@numba.njit(cache=True, nogil=True)
def _axpy(y: FloatArray, a: float, x: FloatArray) -> None:
    """y += a x"""
    for i in range(y.size):
        y[i] += a * x[i]


def gcr(
    system: RelativeSystem,
    cycle: Cycle,
    x: FloatArray,
    rhs: FloatArray,
    tolerance: float,
    max_iterations: int,
) -> int | None:
    """GCR on the fine level, preconditioned by one multigrid cycle; x in place (an
    :class:`~server.planning.live.solver.Accelerator`). The iterations it took when
    every cell's relative residual (recomputed from scratch) met the tolerance."""
    act, diag, coef, _ls, _h, w = system
    r = np.empty(x.size)
    apply_operator(act, diag, coef, x, w, r)
    np.subtract(rhs, r, out=r)
    zs: list[FloatArray] = []
    vs: list[FloatArray] = []
    for it in range(max_iterations + 1):
        if relative_residual(act, diag, r, x) <= tolerance:
            # The recurrence's residual can drift from the true one: check that.
            apply_operator(act, diag, coef, x, w, r)
            np.subtract(rhs, r, out=r)
            if relative_residual(act, diag, r, x) <= tolerance:
                return it
        if it == max_iterations:
            break
        z = np.zeros(x.size)
        cycle.cycle(z, r)
        v = np.empty(x.size)
        apply_operator(act, diag, coef, z, w, v)
        for zk, vk in zip(zs, vs, strict=True):
            b = _dot(v, vk)
            _axpy(v, -b, vk)
            _axpy(z, -b, zk)
        norm = math.sqrt(_dot(v, v))
        if not norm > 0.0:
            break
        v /= norm
        z /= norm
        a = _dot(v, r)
        _axpy(x, a, z)
        _axpy(r, -a, v)
        if len(zs) == _RESTART:
            zs.clear()
            vs.clear()
        zs.append(z)
        vs.append(v)
    return None


# ----------------------------------------------------------------------------- aggregation
# 2 x 2 aggregates: the coarse levels stay 5-point, in the layout of
# server.planning.live.kernels.


@numba.njit(cache=True, nogil=True)
def _coarsen(
    act: Int8Array, diag: FloatArray, coef: FloatArray, ls: FloatArray, h: int, w: int
) -> tuple[Int8Array, FloatArray, FloatArray, FloatArray, FloatArray]:
    """Galerkin operator of 2 x 2 aggregates, in the relative unknowns of both levels.

    In u, the prolongation of an aggregate I is s_c / s_I on its cells (s_I the largest
    s there) and the restriction is its transpose, so the coarse operator of the
    symmetric Laplacian stays symmetric positive definite. In the relative unknowns that
    is a piecewise-constant prolongation, a restriction weighted by t_c = (s_c / s_I)^2
    and coarse coefficients sum of t_c L_cn. Returns the coarse level (active cells,
    diagonal, coefficients, log s) and t for this level's cells.
    """
    s = w + 2
    h2 = (h + 1) // 2
    w2 = (w + 1) // 2
    s2 = w2 + 2
    n2 = (h2 + 2) * s2
    act2 = np.zeros(n2, dtype=np.int8)
    diag2 = np.zeros(n2)
    coef2 = np.zeros((4, n2))
    ls2 = np.full(n2, NEG_INF)
    t = np.zeros(act.size)
    offs = (1, -1, s, -s)
    for i in range(1, h + 1):
        for j in range(1, w + 1):
            k = i * s + j
            if act[k]:
                p = ((i + 1) // 2) * s2 + (j + 1) // 2
                act2[p] = 1
                if ls[k] > ls2[p]:
                    ls2[p] = ls[k]
    for i in range(1, h + 1):
        for j in range(1, w + 1):
            k = i * s + j
            if not act[k]:
                continue
            pi = (i + 1) // 2
            pj = (j + 1) // 2
            p = pi * s2 + pj
            tk = math.exp(2.0 * (ls[k] - ls2[p]))
            t[k] = tk
            diag2[p] += tk * diag[k]
            for q in range(4):
                c = coef[q, k]
                if c == 0.0:
                    continue
                m = k + offs[q]
                mi = m // s
                mj = m - mi * s
                if (mi + 1) // 2 == pi and (mj + 1) // 2 == pj:
                    diag2[p] -= tk * c
                else:
                    coef2[q, p] += tk * c
    for p in range(n2):
        if not act2[p]:
            diag2[p] = 1.0
    return act2, diag2, coef2, ls2, t


@numba.njit(cache=True, nogil=True)
def _restrict_residual(
    act: Int8Array,
    diag: FloatArray,
    coef: FloatArray,
    x: FloatArray,
    rhs: FloatArray,
    t: FloatArray,
    h: int,
    w: int,
    rhs2: FloatArray,
) -> None:
    """rhs2 = sum over each aggregate of t times the residual rhs - A x."""
    s = w + 2
    s2 = (w + 1) // 2 + 2
    rhs2[:] = 0.0
    for i in range(1, h + 1):
        for j in range(1, w + 1):
            k = i * s + j
            if act[k]:
                r = rhs[k] - diag[k] * x[k]
                r += coef[0, k] * x[k + 1] + coef[1, k] * x[k - 1]
                r += coef[2, k] * x[k + s] + coef[3, k] * x[k - s]
                rhs2[((i + 1) // 2) * s2 + (j + 1) // 2] += t[k] * r


@numba.njit(cache=True, nogil=True)
def _prolong_add(act: Int8Array, x: FloatArray, e2: FloatArray, h: int, w: int, a: float) -> None:
    s = w + 2
    s2 = (w + 1) // 2 + 2
    for i in range(1, h + 1):
        for j in range(1, w + 1):
            k = i * s + j
            if act[k]:
                x[k] += a * e2[((i + 1) // 2) * s2 + (j + 1) // 2]


class _Hierarchy:
    """Aggregation levels of one relative system."""

    def __init__(
        self, act: Int8Array, diag: FloatArray, coef: FloatArray, ls: FloatArray, h: int, w: int
    ):
        self.fine = (act, diag, coef, h, w)
        self.levels: list[tuple[Int8Array, FloatArray, FloatArray, int, int]] = [
            (act, diag, coef, h, w)
        ]
        self.weights: list[FloatArray] = []
        while h * w > _COARSEST_CELLS:
            act, diag, coef, ls, t = _coarsen(act, diag, coef, ls, h, w)
            self.weights.append(t)
            h, w = (h + 1) // 2, (w + 1) // 2
            self.levels.append((act, diag, coef, h, w))
        self.rhs = [np.zeros(lv[0].size) for lv in self.levels]

    def cycle(self, x: FloatArray, rhs: FloatArray) -> None:
        """One cycle on the fine level, in place: a K-cycle (Notay and Vassilevski)."""
        self._cycle(0, x, rhs)

    def _cycle(self, level: int, x: FloatArray, rhs: FloatArray) -> None:
        act, diag, coef, h, w = self.levels[level]
        everywhere = (1, h, 1, w)
        if level == len(self.levels) - 1:
            smooth(act, diag, coef, x, rhs, w, everywhere, _COARSEST_SWEEPS, False)
            return
        smooth(act, diag, coef, x, rhs, w, everywhere, SWEEPS, False)
        rhs2 = self.rhs[level + 1]
        _restrict_residual(act, diag, coef, x, rhs, self.weights[level], h, w, rhs2)
        e2 = self._coarse_solve(level + 1, rhs2)
        _prolong_add(act, x, e2, h, w, 1.0)
        smooth(act, diag, coef, x, rhs, w, everywhere, SWEEPS, True)

    def _coarse_solve(self, level: int, rhs: FloatArray) -> FloatArray:
        """Approximately solve a coarse level: two steps of GCR preconditioned by the
        next cycle down (one plain cycle on the coarsest levels)."""
        act, diag, coef, _h, w = self.levels[level]
        z1 = np.zeros(rhs.size)
        self._cycle(level, z1, rhs)
        if level >= len(self.levels) - 2:
            return z1
        v1 = np.empty(rhs.size)
        apply_operator(act, diag, coef, z1, w, v1)
        vv1 = _dot(v1, v1)
        if not vv1 > 0.0:
            return z1
        a1 = _dot(v1, rhs) / vv1
        r1 = rhs.copy()
        _axpy(r1, -a1, v1)
        z2 = np.zeros(rhs.size)
        self._cycle(level, z2, r1)
        v2 = np.empty(rhs.size)
        apply_operator(act, diag, coef, z2, w, v2)
        b = _dot(v2, v1) / vv1
        _axpy(v2, -b, v1)
        _axpy(z2, -b, z1)
        vv2 = _dot(v2, v2)
        a2 = _dot(v2, r1) / vv2 if vv2 > 0.0 else 0.0
        z1 *= a1
        _axpy(z1, a2, z2)
        return z1


class AggregationKCycles:
    """Aggregation levels and a K-cycle per iteration (a
    :class:`~server.planning.live.solver.CycleFactory`)."""

    name = "aggregation"

    def __call__(self, system: RelativeSystem) -> _Hierarchy:
        return _Hierarchy(*system)


STATIC_SCALE: SolverOptions = {"start": static_start}
GCR: SolverOptions = {"accelerate": gcr}
AGGREGATION: SolverOptions = {"multigrid": AggregationKCycles()}
