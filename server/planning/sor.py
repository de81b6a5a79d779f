"""The paper's own solver, as a baseline: phi-form successive over-relaxation.

Section II.A solves eq. (5) for phi (1 on obstacles, 0 at the goal) by repeatedly
replacing each cell with the average of its neighbours. Held in doubles, 1 - phi
rounds to 0 wherever u < 1e-16, so the field goes flat: this module exists to show
that, in benchmarks and tests. Use :class:`server.planning.hpf.LaplaceMap` to plan.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

FloatGrid = npt.NDArray[np.float64]


@numba.njit(cache=True)
def _sor(
    phi: FloatGrid,
    free: npt.NDArray[np.bool_],
    goal_r: int,
    goal_c: int,
    omega: float,
    tol: float,
    max_sweeps: int,
) -> int:
    h, w = phi.shape
    for sweep in range(max_sweeps):
        biggest = 0.0
        for r in range(h):
            for c in range(w):
                if not free[r, c] or (r == goal_r and c == goal_c):
                    continue
                s = 0.0
                s += phi[r - 1, c] if r > 0 else 1.0
                s += phi[r + 1, c] if r < h - 1 else 1.0
                s += phi[r, c - 1] if c > 0 else 1.0
                s += phi[r, c + 1] if c < w - 1 else 1.0
                delta = omega * (0.25 * s - phi[r, c])
                phi[r, c] += delta
                if abs(delta) > biggest:
                    biggest = abs(delta)
        if biggest < tol:
            return sweep + 1
    return max_sweeps


def sor_phi(
    free: npt.NDArray[np.bool_], goal: tuple[int, int], tol: float = 1e-14, max_sweeps: int = 20000
) -> tuple[FloatGrid, int]:
    """Solve eq. (5) for phi by SOR; returns log(1 - phi) (-inf where flat) and the sweeps."""
    phi = np.where(free, 0.5, 1.0)
    phi[goal] = 0.0
    n = max(free.shape)
    omega = 2.0 / (1.0 + math.sin(math.pi / (n + 1)))
    sweeps = _sor(phi, np.ascontiguousarray(free), goal[0], goal[1], omega, tol, max_sweeps)
    u = 1.0 - phi
    with np.errstate(divide="ignore", invalid="ignore"):
        log_u = np.where(free & (u > 0), np.log(np.maximum(u, 1e-320)), -np.inf)
    return log_u, sweeps
