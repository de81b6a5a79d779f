"""The numba kernels of the fine level: the relative system, its smoothing, its
residuals, and the checks a field must pass.

A level is a padded (h + 2) x (w + 2) grid, flattened: row stride w + 2, a ring of
inactive cells around it. Its equation at an active cell k is
    diag[k] x[k] - sum_q coef[q, k] x[nbr_q(k)] = rhs[k]
with coef 0 toward inactive cells. Directions q follow laplace.NEIGHBOURS:
(0, 1), (0, -1), (1, 0), (-1, 0). The coarse levels (9-point) are built in
:mod:`server.planning.live.multigrid`; the coarsest is solved by the dense LU here.
"""

from __future__ import annotations

import math
from typing import NamedTuple

import numba
import numpy as np
import numpy.typing as npt

from server.planning.hpf import FloatGrid

FloatArray = npt.NDArray[np.float64]
Int8Array = npt.NDArray[np.int8]

NEG_INF = -np.inf
_FAR = 600.0  # log-ratios beyond this would overflow or underflow a double
_FILL_STEP = math.log(0.8)  # log s one step beyond a known cell, for cells s lacks


class RelativeSystem(NamedTuple):
    """The fine level of one frame's relative problem, in the layout above: active
    cells, diagonal, coefficients (4, n), log s, and the unpadded height and width."""

    act: Int8Array
    diag: FloatArray
    coef: FloatArray
    log_s: FloatArray
    h: int
    w: int


@numba.njit(cache=True, nogil=True)
def fill_scale(ls: FloatArray, guide: FloatArray, unknown: Int8Array, stride: int) -> None:
    """Give every unknown cell without a finite log s one, breadth first from known ones.

    A filled cell takes its best known neighbour's value, moved by the difference of
    ``guide`` (the static field) between the two cells where the guide knows both, or by
    a fixed step down otherwise.
    """
    n = ls.size
    queue = np.empty(n, dtype=np.int64)
    queued = np.zeros(n, dtype=np.bool_)
    head = 0
    tail = 0
    for k in range(n):
        if unknown[k] and ls[k] == NEG_INF:
            for d in (1, -1, stride, -stride):
                if ls[k + d] != NEG_INF:
                    queue[tail] = k
                    queued[k] = True
                    tail += 1
                    break
    while head < tail:
        k = queue[head]
        head += 1
        best = NEG_INF
        for d in (1, -1, stride, -stride):
            m = k + d
            if ls[m] == NEG_INF:
                continue
            step = _FILL_STEP
            if guide[k] != NEG_INF and guide[m] != NEG_INF:
                step = guide[k] - guide[m]
            if ls[m] + step > best:
                best = ls[m] + step
        ls[k] = best
        for d in (1, -1, stride, -stride):
            m = k + d
            if unknown[m] and ls[m] == NEG_INF and not queued[m]:
                queued[m] = True
                queue[tail] = m
                tail += 1


@numba.njit(cache=True, nogil=True)
def fine_system(
    ls: FloatArray, unknown: Int8Array, goal: int, stride: int
) -> tuple[FloatArray, FloatArray, FloatArray]:
    """The relative system of the fine level: diag 4, coef s_n / s_c, rhs from the goal."""
    n = ls.size
    diag = np.ones(n)
    coef = np.zeros((4, n))
    rhs = np.zeros(n)
    offs = (1, -1, stride, -stride)
    for k in range(n):
        if not unknown[k]:
            continue
        diag[k] = 4.0
        lc = ls[k]
        for q in range(4):
            m = k + offs[q]
            if unknown[m] or m == goal:
                gap = ls[m] - lc
                if not abs(gap) < _FAR:
                    diag[:] = np.nan  # a start so far off that the ratios overflow
                    return diag, coef, rhs
                if unknown[m]:
                    coef[q, k] = math.exp(gap)
                else:
                    rhs[k] += math.exp(gap)
    return diag, coef, rhs


@numba.njit(cache=True, nogil=True)
def smooth(
    act: Int8Array,
    diag: FloatArray,
    coef: FloatArray,
    x: FloatArray,
    rhs: FloatArray,
    w: int,
    window: tuple[int, int, int, int],
    sweeps: int,
    backward: bool,
) -> None:
    """Gauss-Seidel sweeps (lexicographic, or reversed) over rows i0..i1, columns j0..j1."""
    s = w + 2
    i0, i1, j0, j1 = window
    for _ in range(sweeps):
        for ii in range(i1 - i0 + 1):
            i = i1 - ii if backward else i0 + ii
            for jj in range(j1 - j0 + 1):
                j = j1 - jj if backward else j0 + jj
                k = i * s + j
                if act[k]:
                    x[k] = (
                        rhs[k]
                        + coef[0, k] * x[k + 1]
                        + coef[1, k] * x[k - 1]
                        + coef[2, k] * x[k + s]
                        + coef[3, k] * x[k - s]
                    ) / diag[k]


@numba.njit(cache=True, nogil=True)
def residual5(
    act: Int8Array,
    diag: FloatArray,
    coef: FloatArray,
    x: FloatArray,
    rhs: FloatArray,
    w: int,
    r: FloatArray,
) -> None:
    s = w + 2
    for k in range(act.size):
        if act[k]:
            r[k] = (
                rhs[k]
                - diag[k] * x[k]
                + coef[0, k] * x[k + 1]
                + coef[1, k] * x[k - 1]
                + coef[2, k] * x[k + s]
                + coef[3, k] * x[k - s]
            )
        else:
            r[k] = 0.0


@numba.njit(cache=True, nogil=True)
def apply_operator(
    act: Int8Array, diag: FloatArray, coef: FloatArray, x: FloatArray, w: int, y: FloatArray
) -> None:
    """y = A x on the active cells (0 elsewhere)."""
    s = w + 2
    for k in range(act.size):
        if act[k]:
            y[k] = (
                diag[k] * x[k]
                - coef[0, k] * x[k + 1]
                - coef[1, k] * x[k - 1]
                - coef[2, k] * x[k + s]
                - coef[3, k] * x[k - s]
            )
        else:
            y[k] = 0.0


@numba.njit(cache=True, nogil=True)
def relative_residual(act: Int8Array, diag: FloatArray, r: FloatArray, x: FloatArray) -> float:
    """max over active cells of |r| / (diag x): the relative harmonic residual of each
    cell; inf if some x is not positive."""
    worst = 0.0
    for k in range(act.size):
        if act[k]:
            xk = x[k]
            if not xk > 0.0:
                return np.inf
            rel = abs(r[k]) / (diag[k] * xk)
            if rel > worst:
                worst = rel
    return worst


@numba.njit(cache=True, nogil=True)
def has_false_maximum(log_u: FloatGrid, goal_r: int, goal_c: int) -> bool:
    """Whether a cell with u > 0 other than the goal has no neighbour of larger u."""
    h, w = log_u.shape
    for r in range(h):
        for c in range(w):
            v = log_u[r, c]
            if v == NEG_INF or (r == goal_r and c == goal_c):
                continue
            up = (
                (r > 0 and log_u[r - 1, c] > v)
                or (r + 1 < h and log_u[r + 1, c] > v)
                or (c > 0 and log_u[r, c - 1] > v)
                or (c + 1 < w and log_u[r, c + 1] > v)
            )
            if not up:
                return True
    return False


# The coarsest geometric level: small enough (multigrid._DENSE_CELLS) for a dense LU,
# on the 9-point layout of multigrid.py (slot (di + 1) * 3 + (dj + 1); 4 the diagonal).


@numba.njit(cache=True, nogil=True)
def dense_matrix(
    act: Int8Array, a9: FloatArray, w: int
) -> tuple[npt.NDArray[np.int64], FloatArray]:
    """The active cells of a (small) level and the dense matrix of its operator."""
    s = w + 2
    cells = np.flatnonzero(act)
    m = cells.size
    number = np.full(act.size, -1, dtype=np.int64)
    for i in range(m):
        number[cells[i]] = i
    dense = np.zeros((m, m))
    for i in range(m):
        k = cells[i]
        for q in range(9):
            nb = k + (q // 3 - 1) * s + (q % 3 - 1)
            if a9[q, k] != 0.0 and number[nb] >= 0:
                dense[i, number[nb]] += a9[q, k]
    return cells, dense


@numba.njit(cache=True, nogil=True)
def lu_in_place(dense: FloatArray) -> bool:
    """Doolittle LU without pivoting (the coarsest operator is a scaled M-matrix, whose
    LU needs none); whether every pivot was positive."""
    m = dense.shape[0]
    for p in range(m):
        piv = dense[p, p]
        if not piv > 0.0:
            return False
        for i in range(p + 1, m):
            f = dense[i, p] / piv
            if f != 0.0:
                dense[i, p] = f
                for j in range(p + 1, m):
                    dense[i, j] -= f * dense[p, j]
    return True


@numba.njit(cache=True, nogil=True)
def dense_solve(
    cells: npt.NDArray[np.int64], lu: FloatArray, rhs: FloatArray, x: FloatArray
) -> None:
    """x[cells] = A^-1 rhs[cells] with the LU factors of A stored in ``lu``."""
    m = cells.size
    y = np.empty(m)
    for i in range(m):
        t = rhs[cells[i]]
        for j in range(i):
            t -= lu[i, j] * y[j]
        y[i] = t
    for i in range(m - 1, -1, -1):
        t = y[i]
        for j in range(i + 1, m):
            t -= lu[i, j] * y[j]
        y[i] = t / lu[i, i]
    for i in range(m):
        x[cells[i]] = y[i]
