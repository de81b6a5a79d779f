"""Harmonic fields on a live map, re-solved every camera frame and never flat.

The live map is the static map less what the camera sees arrive (people, a door, an
oncoming robot), so it changes every frame. Refactorizing it each frame costs what a
cold :class:`~server.planning.hpf.LaplaceMap` costs, so :class:`LiveFieldSolver`
iterates instead, on a *relative* problem:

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
  that changed since the previous frame come first;
* it stops on the relative residual of every cell, ``|r_c| / (4 w_c)``, the quantity
  ``tests/fields.relative_harmonic_residual`` measures;
* a field that misses the tolerance within its iteration budget, or that has a local
  maximum, is discarded and the map is solved exactly (``LaplaceMap``): the guarantee
  holds on every map, and ``last_method`` says which path a call took.

The candidates measured and not chosen (bench/replan.py --alternatives) remain as
options: scaling by the static field every frame (``warm=False``), GCR accelerated by
the V-cycle (``krylov=True``: a lower median, a higher p95 and more fallbacks) and 2 x 2
aggregation with a K-cycle (``multigrid="aggregation"``).
"""

from __future__ import annotations

import math

import cv2
import numba
import numpy as np
import numpy.typing as npt

from server.planning.hpf import (
    BoolGrid,
    Cell,
    FloatGrid,
    HarmonicField,
    HPFParams,
    LaplaceMap,
)
from shared.errors import NoFreeSpace
from shared.geometry import GridGeometry

FloatArray = npt.NDArray[np.float64]
Int8Array = npt.NDArray[np.int8]

_NEG_INF = -np.inf
_GAP = 3.0  # a coarse node does not interpolate to cells whose log s differs more
_FAR = 600.0  # log-ratios beyond this would overflow or underflow a double
_FILL_STEP = math.log(0.8)  # log s one step beyond a known cell, for cells s lacks


# ----------------------------------------------------------------------------- kernels
# A level is a padded (h + 2) x (w + 2) grid, flattened: row stride w + 2, a ring of
# inactive cells around it. Its equation at an active cell k is
#     diag[k] x[k] - sum_q coef[q, k] x[nbr_q(k)] = rhs[k]
# with coef 0 toward inactive cells. Directions q follow laplace.NEIGHBOURS:
# (0, 1), (0, -1), (1, 0), (-1, 0).


@numba.njit(cache=True, nogil=True)
def _fill_scale(ls: FloatArray, guide: FloatArray, unknown: Int8Array, stride: int) -> None:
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
        if unknown[k] and ls[k] == _NEG_INF:
            for d in (1, -1, stride, -stride):
                if ls[k + d] != _NEG_INF:
                    queue[tail] = k
                    queued[k] = True
                    tail += 1
                    break
    while head < tail:
        k = queue[head]
        head += 1
        best = _NEG_INF
        for d in (1, -1, stride, -stride):
            m = k + d
            if ls[m] == _NEG_INF:
                continue
            step = _FILL_STEP
            if guide[k] != _NEG_INF and guide[m] != _NEG_INF:
                step = guide[k] - guide[m]
            if ls[m] + step > best:
                best = ls[m] + step
        ls[k] = best
        for d in (1, -1, stride, -stride):
            m = k + d
            if unknown[m] and ls[m] == _NEG_INF and not queued[m]:
                queued[m] = True
                queue[tail] = m
                tail += 1


@numba.njit(cache=True, nogil=True)
def _fine_system(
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
    ls2 = np.full(n2, _NEG_INF)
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
def _smooth(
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
def _residual5(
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
def _apply(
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


@numba.njit(cache=True, nogil=True)
def _prolong_add(act: Int8Array, x: FloatArray, e2: FloatArray, h: int, w: int, a: float) -> None:
    s = w + 2
    s2 = (w + 1) // 2 + 2
    for i in range(1, h + 1):
        for j in range(1, w + 1):
            k = i * s + j
            if act[k]:
                x[k] += a * e2[((i + 1) // 2) * s2 + (j + 1) // 2]


@numba.njit(cache=True, nogil=True)
def _relative(act: Int8Array, diag: FloatArray, r: FloatArray, x: FloatArray) -> float:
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
            if v == _NEG_INF or (r == goal_r and c == goal_c):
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


# Geometric levels: vertex-centred 2:1 coarsening (coarse node I sits on fine node 2I),
# bilinear interpolation of w, 9-point Galerkin operators stored as (9, n) arrays with
# slot (di + 1) * 3 + (dj + 1); slot 4 is the diagonal.


@numba.njit(cache=True, nogil=True)
def _parent_rows(i: int, n2: int) -> tuple[int, float, int, float]:
    """The (up to two) coarse rows a fine row i interpolates from, with weights; -1 for
    none (the Dirichlet ring)."""
    if i % 2 == 0:
        return i // 2, 1.0, -1, 0.0
    a = (i - 1) // 2
    b = (i + 1) // 2
    if a < 1:
        return (b, 0.5, -1, 0.0) if b <= n2 else (-1, 0.0, -1, 0.0)
    if b > n2:
        return a, 0.5, -1, 0.0
    return a, 0.5, b, 0.5


@numba.njit(cache=True, nogil=True)
def _five_to_nine(act: Int8Array, diag: FloatArray, coef: FloatArray) -> FloatArray:
    """The fine 5-point operator in the 9-slot layout (A x = sum_q a[q] x[k + off_q])."""
    n = act.size
    a9 = np.zeros((9, n))
    for k in range(n):
        if act[k]:
            a9[4, k] = diag[k]
            a9[5, k] = -coef[0, k]
            a9[3, k] = -coef[1, k]
            a9[7, k] = -coef[2, k]
            a9[1, k] = -coef[3, k]
    return a9


@numba.njit(cache=True, nogil=True)
def _transfer_weights(
    act: Int8Array, ls: FloatArray, ls2: FloatArray, h: int, w: int
) -> tuple[FloatArray, FloatArray]:
    """Restriction and prolongation weights between a level (log s ``ls``) and the next
    coarser one (log s ``ls2``, -inf on inactive nodes): P_cI s_c / s_I and P_cI s_I / s_c
    for each fine cell's (up to 4) parents, 0 where the two differ by more than _GAP."""
    s = w + 2
    h2 = h // 2
    w2 = w // 2
    s2 = w2 + 2
    restrict = np.zeros((4, act.size))
    prolong = np.zeros((4, act.size))
    for i in range(1, h + 1):
        ra, wa, rb, wb = _parent_rows(i, h2)
        for j in range(1, w + 1):
            k = i * s + j
            if not act[k]:
                continue
            ca, va, cb, vb = _parent_rows(j, w2)
            for m in range(4):
                pr = ra if m < 2 else rb
                pc = ca if m % 2 == 0 else cb
                if pr < 0 or pc < 0:
                    continue
                gap = ls[k] - ls2[pr * s2 + pc]
                if not abs(gap) <= _GAP:
                    continue  # across a gap or a wall: u differs too much to share
                weight = (wa if m < 2 else wb) * (va if m % 2 == 0 else vb)
                ratio = math.exp(gap)
                restrict[m, k] = weight * ratio
                prolong[m, k] = weight / ratio
    return restrict, prolong


@numba.njit(cache=True, nogil=True)
def _galerkin(
    act: Int8Array, a9: FloatArray, ls: FloatArray, h: int, w: int
) -> tuple[Int8Array, FloatArray, FloatArray, FloatArray, FloatArray]:
    """The coarse level of a 9-point level, and the transfer weights between the two.

    The correction is interpolated bilinearly in u (where the smoother leaves errors
    smooth), and the coarse operator is the Galerkin product of the Laplacian; both are
    written in the relative unknowns, where u = s w. With s_I the largest s of fine cells
    around coarse node I, a fine cell c takes P_cI s_I / s_c of the coarse correction
    (``prolong``) and gives P_cI s_c / s_I of its residual (``restrict``), and the coarse
    operator is sum restrict_cI L_cn prolong_nJ. Returns the coarse active nodes,
    operator and log s, and the two weight arrays, (4, n) over each fine cell's parents.
    """
    s = w + 2
    h2 = h // 2
    w2 = w // 2
    s2 = w2 + 2
    n2 = (h2 + 2) * s2
    act2 = np.zeros(n2, dtype=np.int8)
    ls2 = np.full(n2, _NEG_INF)
    for i in range(1, h + 1):
        ra, _wa, rb, _wb = _parent_rows(i, h2)
        for j in range(1, w + 1):
            k = i * s + j
            if not act[k]:
                continue
            ca, _va, cb, _vb = _parent_rows(j, w2)
            for pr in (ra, rb):
                if pr < 0:
                    continue
                for pc in (ca, cb):
                    if pc < 0:
                        continue
                    p = pr * s2 + pc
                    act2[p] = 1
                    if ls[k] > ls2[p]:
                        ls2[p] = ls[k]
    for pr in range(1, h2 + 1):
        for pc in range(1, w2 + 1):
            own = 2 * pr * s + 2 * pc
            if act[own]:
                ls2[pr * s2 + pc] = ls[own]
    restrict, prolong = _transfer_weights(act, ls, ls2, h, w)
    a9c = np.zeros((9, n2))
    for i in range(1, h + 1):
        ra, _wa, rb, _wb = _parent_rows(i, h2)
        for j in range(1, w + 1):
            k = i * s + j
            if not act[k]:
                continue
            ca, _va, cb, _vb = _parent_rows(j, w2)
            for q in range(9):
                aq = a9[q, k]
                if aq == 0.0:
                    continue
                ni = i + q // 3 - 1
                nj = j + q % 3 - 1
                nk = ni * s + nj
                if not act[nk]:
                    continue
                na, _x1, nb, _x2 = _parent_rows(ni, h2)
                nca, _x3, ncb, _x4 = _parent_rows(nj, w2)
                for mm in range(4):
                    pn = prolong[mm, nk]
                    if pn == 0.0:
                        continue
                    qr = na if mm < 2 else nb
                    qc = nca if mm % 2 == 0 else ncb
                    apn = aq * pn
                    for m in range(4):
                        rw = restrict[m, k]
                        if rw == 0.0:
                            continue
                        pr = ra if m < 2 else rb
                        pc = ca if m % 2 == 0 else cb
                        a9c[(qr - pr + 1) * 3 + (qc - pc + 1), pr * s2 + pc] += rw * apn
    for p in range(n2):
        if not act2[p]:
            a9c[4, p] = 1.0
    return act2, a9c, ls2, restrict, prolong


@numba.njit(cache=True, nogil=True)
def _smooth9(
    act: Int8Array,
    a9: FloatArray,
    x: FloatArray,
    rhs: FloatArray,
    w: int,
    sweeps: int,
    backward: bool,
) -> None:
    s = w + 2
    n = act.size
    for _ in range(sweeps):
        for kk in range(n):
            k = n - 1 - kk if backward else kk
            if act[k]:
                t = rhs[k]
                t -= a9[0, k] * x[k - s - 1] + a9[1, k] * x[k - s] + a9[2, k] * x[k - s + 1]
                t -= a9[3, k] * x[k - 1] + a9[5, k] * x[k + 1]
                t -= a9[6, k] * x[k + s - 1] + a9[7, k] * x[k + s] + a9[8, k] * x[k + s + 1]
                x[k] = t / a9[4, k]


@numba.njit(cache=True, nogil=True)
def _residual9(
    act: Int8Array, a9: FloatArray, x: FloatArray, rhs: FloatArray, w: int, r: FloatArray
) -> None:
    s = w + 2
    for k in range(act.size):
        if act[k]:
            t = rhs[k] - a9[4, k] * x[k]
            t -= a9[0, k] * x[k - s - 1] + a9[1, k] * x[k - s] + a9[2, k] * x[k - s + 1]
            t -= a9[3, k] * x[k - 1] + a9[5, k] * x[k + 1]
            t -= a9[6, k] * x[k + s - 1] + a9[7, k] * x[k + s] + a9[8, k] * x[k + s + 1]
            r[k] = t
        else:
            r[k] = 0.0


@numba.njit(cache=True, nogil=True)
def _bilinear_restrict(r: FloatArray, pw: FloatArray, h: int, w: int, rhs2: FloatArray) -> None:
    s = w + 2
    h2 = h // 2
    w2 = w // 2
    s2 = w2 + 2
    rhs2[:] = 0.0
    for i in range(1, h + 1):
        ra, _wa, rb, _wb = _parent_rows(i, h2)
        for j in range(1, w + 1):
            k = i * s + j
            rk = r[k]
            if rk == 0.0:
                continue
            ca, _va, cb, _vb = _parent_rows(j, w2)
            if pw[0, k] != 0.0:
                rhs2[ra * s2 + ca] += pw[0, k] * rk
            if pw[1, k] != 0.0:
                rhs2[ra * s2 + cb] += pw[1, k] * rk
            if pw[2, k] != 0.0:
                rhs2[rb * s2 + ca] += pw[2, k] * rk
            if pw[3, k] != 0.0:
                rhs2[rb * s2 + cb] += pw[3, k] * rk


@numba.njit(cache=True, nogil=True)
def _bilinear_add(
    act: Int8Array, x: FloatArray, e2: FloatArray, pw: FloatArray, h: int, w: int
) -> None:
    """x += the coarse correction e2, interpolated with the weights ``pw``."""
    s = w + 2
    h2 = h // 2
    w2 = w // 2
    s2 = w2 + 2
    for i in range(1, h + 1):
        ra, _wa, rb, _wb = _parent_rows(i, h2)
        for j in range(1, w + 1):
            k = i * s + j
            if not act[k]:
                continue
            ca, _va, cb, _vb = _parent_rows(j, w2)
            t = 0.0
            if pw[0, k] != 0.0:
                t += pw[0, k] * e2[ra * s2 + ca]
            if pw[1, k] != 0.0:
                t += pw[1, k] * e2[ra * s2 + cb]
            if pw[2, k] != 0.0:
                t += pw[2, k] * e2[rb * s2 + ca]
            if pw[3, k] != 0.0:
                t += pw[3, k] * e2[rb * s2 + cb]
            x[k] += t


@numba.njit(cache=True, nogil=True)
def _dense_matrix(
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
def _lu_in_place(dense: FloatArray) -> bool:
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
def _dense_solve(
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


# ----------------------------------------------------------------------------- solver


class _Hierarchy:
    """Aggregation levels of one relative system (an alternative; see the bench)."""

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
            _smooth(act, diag, coef, x, rhs, w, everywhere, _COARSEST_SWEEPS, False)
            return
        _smooth(act, diag, coef, x, rhs, w, everywhere, _SWEEPS, False)
        rhs2 = self.rhs[level + 1]
        _restrict_residual(act, diag, coef, x, rhs, self.weights[level], h, w, rhs2)
        e2 = self._coarse_solve(level + 1, rhs2)
        _prolong_add(act, x, e2, h, w, 1.0)
        _smooth(act, diag, coef, x, rhs, w, everywhere, _SWEEPS, True)

    def _coarse_solve(self, level: int, rhs: FloatArray) -> FloatArray:
        """Approximately solve a coarse level: two steps of GCR preconditioned by the
        next cycle down (one plain cycle on the coarsest levels)."""
        act, diag, coef, _h, w = self.levels[level]
        z1 = np.zeros(rhs.size)
        self._cycle(level, z1, rhs)
        if level >= len(self.levels) - 2:
            return z1
        v1 = np.empty(rhs.size)
        _apply(act, diag, coef, z1, w, v1)
        vv1 = _dot(v1, v1)
        if not vv1 > 0.0:
            return z1
        a1 = _dot(v1, rhs) / vv1
        r1 = rhs.copy()
        _axpy(r1, -a1, v1)
        z2 = np.zeros(rhs.size)
        self._cycle(level, z2, r1)
        v2 = np.empty(rhs.size)
        _apply(act, diag, coef, z2, w, v2)
        b = _dot(v2, v1) / vv1
        _axpy(v2, -b, v1)
        _axpy(z2, -b, z1)
        vv2 = _dot(v2, v2)
        a2 = _dot(v2, r1) / vv2 if vv2 > 0.0 else 0.0
        z1 *= a1
        _axpy(z1, a2, z2)
        return z1


class _Geometric:
    """Geometric multigrid levels of one relative system: bilinear w, Galerkin."""

    def __init__(
        self, act: Int8Array, diag: FloatArray, coef: FloatArray, ls: FloatArray, h: int, w: int
    ):
        self.fine = (act, diag, coef, h, w)
        a9 = _five_to_nine(act, diag, coef)
        self.levels: list[tuple[Int8Array, FloatArray, int, int]] = []
        self.weights: list[FloatArray] = []
        self.prolongs: list[FloatArray] = []
        self.scales: list[FloatArray] = []
        lact = act
        while True:
            lact, a9, ls, pr, pp = _galerkin(lact, a9, ls, h, w)
            self.weights.append(pr)
            self.prolongs.append(pp)
            self.scales.append(ls)
            h, w = h // 2, w // 2
            self.levels.append((lact, a9, h, w))
            if h * w <= _DENSE_CELLS or h < 3 or w < 3:
                break
        cells, dense = _dense_matrix(lact, a9, w)
        self.cells = cells
        self.ok = _lu_in_place(dense)
        self.lu = dense
        self.r = [np.zeros(act.size)] + [np.zeros(lv[0].size) for lv in self.levels]
        self.rhs = [np.zeros(lv[0].size) for lv in self.levels]
        self.x = [np.zeros(lv[0].size) for lv in self.levels]

    def cycle(self, x: FloatArray, rhs: FloatArray) -> None:
        act, diag, coef, h, w = self.fine
        everywhere = (1, h, 1, w)
        _smooth(act, diag, coef, x, rhs, w, everywhere, _SWEEPS, False)
        r = self.r[0]
        _residual5(act, diag, coef, x, rhs, w, r)
        _bilinear_restrict(r, self.weights[0], h, w, self.rhs[0])
        self._cycle(0)
        _bilinear_add(act, x, self.x[0], self.prolongs[0], h, w)
        _smooth(act, diag, coef, x, rhs, w, everywhere, _SWEEPS, True)

    def _cycle(self, level: int) -> None:
        act, a9, h, w = self.levels[level]
        x, rhs = self.x[level], self.rhs[level]
        x[:] = 0.0
        if level == len(self.levels) - 1:
            _dense_solve(self.cells, self.lu, rhs, x)
            return
        _smooth9(act, a9, x, rhs, w, _SWEEPS, False)
        r = self.r[level + 1]
        _residual9(act, a9, x, rhs, w, r)
        _bilinear_restrict(r, self.weights[level + 1], h, w, self.rhs[level + 1])
        self._cycle(level + 1)
        _bilinear_add(act, x, self.x[level + 1], self.prolongs[level + 1], h, w)
        _smooth9(act, a9, x, rhs, w, _SWEEPS, True)


_DENSE_CELLS = 100
_COARSEST_CELLS = 200  # the coarsest level has at most this many cells
_COARSEST_SWEEPS = 60
_SWEEPS = 2  # Gauss-Seidel sweeps before and after each coarse correction
_RESTART = 6  # GCR directions kept before a restart
_LOCAL_WORK = 4.0  # sweeps of the whole map spent relaxing around the change first
_MARGIN = 6  # cells around the changed ones that the local relaxation covers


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
    """

    def __init__(
        self,
        static_free: BoolGrid,
        params: HPFParams | None = None,
        *,
        tolerance: float = 1e-7,
        max_iterations: int = 30,
        warm: bool = True,
        multigrid: str = "geometric",
        krylov: bool = False,
    ) -> None:
        self.params = params or HPFParams()
        self.static = LaplaceMap(static_free, self.params)
        self.tolerance = tolerance
        self.max_iterations = max_iterations
        # The alternatives the bench compares (bench/replan.py --alternatives):
        self.warm = warm  # False: scale by the static field, not the previous frame's
        if multigrid not in ("geometric", "aggregation"):
            raise ValueError(f"unknown multigrid {multigrid!r}")
        self.multigrid = multigrid  # "aggregation": 2 x 2 aggregates and a K-cycle
        self.restart = _RESTART if krylov else 0  # 0: plain V-cycles (the default)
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
        guide = self.static_field(goal).log_u
        prev = self._previous.get(goal)
        warm = self.warm and prev is not None
        start = prev.log_u if warm and prev is not None else guide
        h, w = self.shape
        _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
        reach = np.asarray(labels) == labels[goal]
        unknown = np.zeros((h + 2, w + 2), dtype=np.int8)
        unknown[1:-1, 1:-1] = reach
        unknown[goal[0] + 1, goal[1] + 1] = 0
        act = unknown.ravel()
        ls = np.full((h + 2, w + 2), _NEG_INF)
        ls[1:-1, 1:-1] = np.where(reach, start, _NEG_INF)
        ls[goal[0] + 1, goal[1] + 1] = 0.0
        padded_guide = np.full((h + 2, w + 2), _NEG_INF)
        padded_guide[1:-1, 1:-1] = guide
        log_s = ls.ravel()
        stride = w + 2
        _fill_scale(log_s, padded_guide.ravel(), act, stride)
        diag, coef, rhs = _fine_system(log_s, act, (goal[0] + 1) * stride + goal[1] + 1, stride)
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
            _smooth(act, diag, coef, x, rhs, w, window, sweeps, False)
        mg: _Geometric | _Hierarchy
        if self.multigrid == "geometric":
            mg = _Geometric(act, diag, coef, log_s, h, w)
            if not mg.ok:
                return None
        else:
            mg = _Hierarchy(act, diag, coef, log_s, h, w)
        if not self._gcr(mg, x, rhs):
            return None
        with np.errstate(divide="ignore", invalid="ignore"):
            log_u = np.where(act == 1, log_s + np.log(x), _NEG_INF).reshape(h + 2, w + 2)
        log_u = np.ascontiguousarray(log_u[1:-1, 1:-1])
        log_u[goal] = 0.0
        if has_false_maximum(log_u, goal[0], goal[1]):
            return None
        self.last_method = f"{'warm' if warm else 'static'}-{self.multigrid}"
        return HarmonicField(free, goal, log_u, 1)

    def _gcr(self, mg: _Hierarchy | _Geometric, x: FloatArray, rhs: FloatArray) -> bool:
        """GCR on the fine level, preconditioned by one multigrid cycle; x in place. Whether
        every cell's relative residual (recomputed from scratch) met the tolerance."""
        act, diag, coef, _h, w = mg.fine
        r = np.empty(x.size)
        _apply(act, diag, coef, x, w, r)
        np.subtract(rhs, r, out=r)
        zs: list[FloatArray] = []
        vs: list[FloatArray] = []
        if self.restart == 0:
            for it in range(self.max_iterations + 1):
                _apply(act, diag, coef, x, w, r)
                np.subtract(rhs, r, out=r)
                if _relative(act, diag, r, x) <= self.tolerance:
                    self.last_iterations = it
                    return True
                if it < self.max_iterations:
                    mg.cycle(x, rhs)
            self.last_iterations = self.max_iterations
            return False
        for it in range(self.max_iterations + 1):
            if _relative(act, diag, r, x) <= self.tolerance:
                # The recurrence's residual can drift from the true one: check that.
                _apply(act, diag, coef, x, w, r)
                np.subtract(rhs, r, out=r)
                if _relative(act, diag, r, x) <= self.tolerance:
                    self.last_iterations = it
                    return True
            if it == self.max_iterations:
                break
            z = np.zeros(x.size)
            mg.cycle(z, r)
            v = np.empty(x.size)
            _apply(act, diag, coef, z, w, v)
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
            if len(zs) == self.restart:
                zs.clear()
                vs.clear()
            zs.append(z)
            vs.append(v)
        self.last_iterations = self.max_iterations
        return False


class _GoalCheck:
    """What LaplaceMap.check_goal reads of a map (``shape`` and ``free``), so that the
    live solver raises exactly its errors without factorizing anything."""

    def __init__(self, free: BoolGrid) -> None:
        self.free = free
        self.shape = (int(free.shape[0]), int(free.shape[1]))


_WARM_GOALS = 32  # warm starts kept: a fleet of 16, each with a goal and a waiting place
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
