"""The 5-point Laplacian of a grid map as a sparse matrix, and its factorization.

Unknowns are the free cells, numbered in row-major order. Blocked cells and cells
outside the grid are Dirichlet 0 and do not appear; a free cell's row is
``4 u_c - sum(u_n for free 4-neighbours n)``.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np
import numpy.typing as npt
import scipy.sparse as sp
import scipy.sparse.linalg as spla

from shared.errors import SolverFailed

BoolGrid = npt.NDArray[np.bool_]
IntArray = npt.NDArray[np.int64]
FloatArray = npt.NDArray[np.float64]

# (drow, dcol) of the four neighbours the 5-point stencil couples.
NEIGHBOURS: tuple[tuple[int, int], ...] = ((0, 1), (0, -1), (1, 0), (-1, 0))


@dataclass(frozen=True)
class CellIndex:
    """Numbering of the free cells of a grid."""

    shape: tuple[int, int]
    cells: IntArray  # flat grid index of unknown k
    number: IntArray = field(repr=False)  # unknown number of each grid cell, -1 if blocked

    @classmethod
    def of(cls, free: BoolGrid) -> CellIndex:
        cells = np.flatnonzero(free).astype(np.int64)
        number = np.full(free.size, -1, dtype=np.int64)
        number[cells] = np.arange(cells.size, dtype=np.int64)
        return cls((int(free.shape[0]), int(free.shape[1])), cells, number)

    @property
    def size(self) -> int:
        return int(self.cells.size)

    def neighbours(self, cells: IntArray) -> list[IntArray]:
        """For each stencil direction, the flat index of each cell's neighbour or -1."""
        h, w = self.shape
        rows, cols = np.divmod(cells, w)
        out = []
        for dr, dc in NEIGHBOURS:
            r2, c2 = rows + dr, cols + dc
            inside = (r2 >= 0) & (r2 < h) & (c2 >= 0) & (c2 < w)
            nbr = np.where(inside, r2 * w + c2, -1)
            out.append(nbr.astype(np.int64))
        return out


def laplacian(index: CellIndex) -> sp.csc_matrix:
    """The 5-point Dirichlet Laplacian over the free cells (symmetric positive definite)."""
    n = index.size
    rows = [np.arange(n)]
    cols = [np.arange(n)]
    vals = [np.full(n, 4.0)]
    for nbr in index.neighbours(index.cells):
        j = np.where(nbr >= 0, index.number[np.maximum(nbr, 0)], -1)
        coupled = j >= 0
        rows.append(np.flatnonzero(coupled))
        cols.append(j[coupled])
        vals.append(np.full(int(coupled.sum()), -1.0))
    return sp.csc_matrix(
        (np.concatenate(vals), (np.concatenate(rows), np.concatenate(cols))), shape=(n, n)
    )


class Factorization:
    """A sparse LU (in effect Cholesky) factorization of a Dirichlet Laplacian.

    The matrix is a symmetric M-matrix, so a symmetric fill-reducing ordering and no
    pivoting are stable. With a non-negative right-hand side, the triangular solves only
    ever add non-negative terms, so tiny solution values keep their relative accuracy:
    what matters for a field that spans hundreds of decades.
    """

    def __init__(self, matrix: sp.csc_matrix) -> None:
        try:
            self._lu = spla.splu(
                matrix,
                permc_spec="MMD_AT_PLUS_A",
                diag_pivot_thresh=0.0,
                options={"SymmetricMode": True},
            )
        except RuntimeError as exc:  # SuperLU reports a singular matrix this way
            raise SolverFailed(f"factorization of the Laplacian failed: {exc}") from exc
        self.size = int(matrix.shape[0])

    def solve(self, rhs: FloatArray) -> FloatArray:
        return self._lu.solve(rhs)  # type: ignore[no-any-return]


def dirichlet_system(
    free: BoolGrid, goal: tuple[int, int]
) -> tuple[sp.csc_matrix, FloatArray, CellIndex]:
    """Eq. (5) for u = 1 - phi as a plain linear system, the textbook way.

    Unknowns are the free cells other than the goal; the goal's value 1 moves to the
    right-hand side of its neighbours. Baselines and tests solve this directly.
    """
    inner = free.copy()
    inner[goal] = False
    index = CellIndex.of(inner)
    rhs = np.zeros(index.size)
    _h, w = free.shape
    goal_flat = goal[0] * w + goal[1]
    for nbr in index.neighbours(index.cells):
        rhs[nbr == goal_flat] += 1.0
    return laplacian(index), rhs, index
