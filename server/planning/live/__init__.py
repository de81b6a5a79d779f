"""Harmonic fields on a live map, re-solved every camera frame and never flat.

The live map is the static map less what the camera sees arrive (people, a door, an
oncoming robot), so it changes every frame. The field is not refactorized each frame:
it is iterated on a *relative* problem, w = u / s with s a field already known on
nearly the same map, by warm geometric multigrid, and the map is solved exactly when
the iteration cannot show its field accurate (the method, and why:
:mod:`server.planning.live.solver`).

- :mod:`~server.planning.live.kernels`: the numba kernels of the fine 5-point level
  (the relative system, Gauss-Seidel, residuals, the false-maximum check) and the dense
  LU of the coarsest level;
- :mod:`~server.planning.live.multigrid`: the geometric hierarchy (9-point Galerkin
  levels, bilinear transfers in u) and its V-cycle;
- :mod:`~server.planning.live.solver`: :class:`LiveFieldSolver` and the strategies it
  takes (the candidates not chosen are in bench/live_variants.py);
- :mod:`~server.planning.live.field`: :class:`LiveField`, what the server runs, on a
  grid coarser than the camera's.

:class:`~server.planning.hpf.HarmonicPlanner` re-solves through :class:`LiveField`,
which this package gives it when imported: hpf imports nothing of it.
"""

from server.planning.live.field import (
    FIELD_CELL_M,
    LIVE_TOLERANCE,
    LiveField,
    compile_kernels,
    field_factor,
    pool_free,
)
from server.planning.live.kernels import has_false_maximum
from server.planning.live.solver import LiveFieldSolver

__all__ = [
    "FIELD_CELL_M",
    "LIVE_TOLERANCE",
    "LiveField",
    "LiveFieldSolver",
    "compile_kernels",
    "field_factor",
    "has_false_maximum",
    "pool_free",
]
