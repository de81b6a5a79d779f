"""The geometric hierarchy of the chosen method: V(2, 2) cycles on a relative system.

Coarse levels are vertex-centred and 2:1, the correction is interpolated bilinearly *in
u* (where smoothing leaves the error smooth) and the coarse operators are Galerkin
products (which follow obstacles of any shape without geometry code), all written in
the relative unknowns. A coarse node does not interpolate to cells whose u differs from
its own by more than e^3 (the far side of a thin wall, a gap almost shut), which keeps
corrections relative. The fine level is the 5-point system of
:mod:`server.planning.live.kernels`; the levels below it are 9-point, down to one small
enough for a dense LU.
"""

from __future__ import annotations

import math

import numba
import numpy as np

from server.planning.live.kernels import (
    NEG_INF,
    FloatArray,
    Int8Array,
    RelativeSystem,
    dense_matrix,
    dense_solve,
    lu_in_place,
    residual5,
    smooth,
)

_GAP = 3.0  # a coarse node does not interpolate to cells whose log s differs more
_DENSE_CELLS = 100  # coarsening stops at the first level with at most this many cells
SWEEPS = 2  # Gauss-Seidel sweeps before and after each coarse correction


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
    ls2 = np.full(n2, NEG_INF)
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
        cells, dense = dense_matrix(lact, a9, w)
        self.cells = cells
        self.ok = lu_in_place(dense)
        self.lu = dense
        self.r = [np.zeros(act.size)] + [np.zeros(lv[0].size) for lv in self.levels]
        self.rhs = [np.zeros(lv[0].size) for lv in self.levels]
        self.x = [np.zeros(lv[0].size) for lv in self.levels]

    def cycle(self, x: FloatArray, rhs: FloatArray) -> None:
        act, diag, coef, h, w = self.fine
        everywhere = (1, h, 1, w)
        smooth(act, diag, coef, x, rhs, w, everywhere, SWEEPS, False)
        r = self.r[0]
        residual5(act, diag, coef, x, rhs, w, r)
        _bilinear_restrict(r, self.weights[0], h, w, self.rhs[0])
        self._cycle(0)
        _bilinear_add(act, x, self.x[0], self.prolongs[0], h, w)
        smooth(act, diag, coef, x, rhs, w, everywhere, SWEEPS, True)

    def _cycle(self, level: int) -> None:
        act, a9, h, w = self.levels[level]
        x, rhs = self.x[level], self.rhs[level]
        x[:] = 0.0
        if level == len(self.levels) - 1:
            dense_solve(self.cells, self.lu, rhs, x)
            return
        _smooth9(act, a9, x, rhs, w, SWEEPS, False)
        r = self.r[level + 1]
        _residual9(act, a9, x, rhs, w, r)
        _bilinear_restrict(r, self.weights[level + 1], h, w, self.rhs[level + 1])
        self._cycle(level + 1)
        _bilinear_add(act, x, self.x[level + 1], self.prolongs[level + 1], h, w)
        _smooth9(act, a9, x, rhs, w, SWEEPS, True)


class GeometricVCycles:
    """The chosen multigrid (the default of :class:`~server.planning.live.solver.LiveFieldSolver`):
    one geometric V(2, 2) cycle per iteration."""

    name = "geometric"

    def __call__(self, system: RelativeSystem) -> _Geometric | None:
        """The hierarchy of ``system``, or None when its coarsest LU meets a pivot that
        is not positive (the map is then solved directly)."""
        mg = _Geometric(*system)
        return mg if mg.ok else None
