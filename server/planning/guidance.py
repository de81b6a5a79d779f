"""Guidance from a harmonic field: paper equations (6) and (7), compiled with numba.

Positions are sub-pixel (row, col) with integer values at cell centres. The guidance V
is the normalised negative gradient of phi = 1 - u, i.e. the normalised gradient of u,
computed from log u so that it stays exact where u itself underflows.

One step of eq. (7) moves a position by V times the step length G_D (one pixel). Steps
are kept inside free cells: a step that would cross into a blocked cell slides along
the wall instead, or falls back to the best neighbouring cell centre. That keeps the
streamline safe in corridors one pixel wide, where a diagonal step would cut a corner.
"""

from __future__ import annotations

import math

import numba
import numpy as np
import numpy.typing as npt

FloatGrid = npt.NDArray[np.float64]
BoolGrid = npt.NDArray[np.bool_]

# Outcome codes of a traced streamline.
REACHED = 1
STUCK = 2
TOO_LONG = 3
BLOCKED_START = 4

_NEG_INF = -np.inf


@numba.njit(cache=True)
def _ratio(log_u: FloatGrid, r: int, c: int, lc: float) -> float:
    """u at (r, c) divided by u at the centre cell; -1 off the grid or where u is 0 (an
    obstacle): below every real ratio, which is positive, so such a side never wins."""
    h, w = log_u.shape
    if r < 0 or r >= h or c < 0 or c >= w:
        return -1.0
    lv = log_u[r, c]
    if lv == _NEG_INF:
        return -1.0
    return math.exp(lv - lc)


@numba.njit(cache=True)
def _axis_slope(plus: float, minus: float) -> float:
    """Ascent of u/u_c along one axis; a negative ratio marks a blocked neighbour.

    Central difference where u rises through the cell; where both neighbours are higher
    (a saddle across this axis) the steeper side, so that the flow leaves the saddle
    instead of oscillating across it; zero where both are lower or blocked.
    """
    up_plus = plus - 1.0 if plus >= 0.0 else -1.0
    up_minus = minus - 1.0 if minus >= 0.0 else -1.0
    if up_plus <= 0.0 and up_minus <= 0.0:
        return 0.0
    if up_plus > 0.0 and up_minus > 0.0:
        return up_plus if up_plus >= up_minus else -up_minus
    if plus >= 0.0 and minus >= 0.0:
        return 0.5 * (plus - minus)
    return up_plus if up_plus > 0.0 else -up_minus


# Whole-grid work, made off the frame path: it lets the frame loop run meanwhile. The
# kernels a command calls (a step, a reference point) keep the GIL: released, it would
# have to be won back from the world's thread, which costs a command more than it saves.
@numba.njit(cache=True, nogil=True)
def cell_directions(log_u: FloatGrid, goal_r: int, goal_c: int) -> FloatGrid:
    """Unit guidance vector (drow, dcol) of eq. (6) at every cell centre.

    Central differences where both neighbours along an axis are free; one-sided ones
    toward a single free neighbour only when it lies uphill, so that no vector points
    into a wall. Zero at the goal and where u is 0 (blocked or unreachable).
    """
    h, w = log_u.shape
    out = np.zeros((h, w, 2))
    for r in range(h):
        for c in range(w):
            lc = log_u[r, c]
            if lc == _NEG_INF or (r == goal_r and c == goal_c):
                continue
            n = _ratio(log_u, r + 1, c, lc)
            s = _ratio(log_u, r - 1, c, lc)
            e = _ratio(log_u, r, c + 1, lc)
            wv = _ratio(log_u, r, c - 1, lc)
            dr = _axis_slope(n, s)
            dc = _axis_slope(e, wv)
            norm = math.hypot(dr, dc)
            if norm == 0.0:
                # A symmetric saddle: step toward the highest neighbour instead.
                best = 1.0
                if n > best:
                    best, dr, dc = n, 1.0, 0.0
                if s > best:
                    best, dr, dc = s, -1.0, 0.0
                if e > best:
                    best, dr, dc = e, 0.0, 1.0
                if wv > best:
                    best, dr, dc = wv, 0.0, -1.0
                norm = math.hypot(dr, dc)
                if norm == 0.0:
                    continue
            out[r, c, 0] = dr / norm
            out[r, c, 1] = dc / norm
    return out


@numba.njit(cache=True)
def _is_free(log_u: FloatGrid, r: float, c: float) -> bool:
    h, w = log_u.shape
    ri = math.floor(r + 0.5)
    ci = math.floor(c + 0.5)
    if ri < 0 or ri >= h or ci < 0 or ci >= w:
        return False
    return bool(log_u[ri, ci] != _NEG_INF)


@numba.njit(cache=True)
def direction_at(dirs: FloatGrid, log_u: FloatGrid, r: float, c: float) -> tuple[float, float]:
    """V of eq. (6) at a sub-pixel position: bilinear over the free neighbouring cells."""
    h, w = log_u.shape
    r0 = math.floor(r)
    c0 = math.floor(c)
    fr = r - r0
    fc = c - c0
    vr = 0.0
    vc = 0.0
    for k in range(4):
        rr = r0 + (k >> 1)
        cc = c0 + (k & 1)
        wt = (fr if k >> 1 else 1.0 - fr) * (fc if k & 1 else 1.0 - fc)
        if wt == 0.0 or rr < 0 or rr >= h or cc < 0 or cc >= w:
            continue
        if log_u[rr, cc] == _NEG_INF:
            continue
        vr += wt * dirs[rr, cc, 0]
        vc += wt * dirs[rr, cc, 1]
    norm = math.hypot(vr, vc)
    if norm < 1e-12:
        ri = math.floor(r + 0.5)
        ci = math.floor(c + 0.5)
        if 0 <= ri < h and 0 <= ci < w:
            return dirs[ri, ci, 0], dirs[ri, ci, 1]
        return 0.0, 0.0
    return vr / norm, vc / norm


@numba.njit(cache=True)
def _segment_free(log_u: FloatGrid, r: float, c: float, r2: float, c2: float) -> bool:
    for k in range(1, 5):
        t = 0.25 * k
        if not _is_free(log_u, r + t * (r2 - r), c + t * (c2 - c)):
            return False
    return True


@numba.njit(cache=True)
def potential(log_u: FloatGrid, r: float, c: float) -> float:
    """ln of u interpolated bilinearly between cell centres (blocked cells count as 0)."""
    h, w = log_u.shape
    r0 = math.floor(r)
    c0 = math.floor(c)
    fr = r - r0
    fc = c - c0
    top = _NEG_INF
    for k in range(4):
        rr = r0 + (k >> 1)
        cc = c0 + (k & 1)
        if 0 <= rr < h and 0 <= cc < w and log_u[rr, cc] > top:
            top = log_u[rr, cc]
    if top == _NEG_INF:
        return _NEG_INF
    total = 0.0
    for k in range(4):
        rr = r0 + (k >> 1)
        cc = c0 + (k & 1)
        wt = (fr if k >> 1 else 1.0 - fr) * (fc if k & 1 else 1.0 - fc)
        if wt > 0.0 and 0 <= rr < h and 0 <= cc < w and log_u[rr, cc] != _NEG_INF:
            total += wt * math.exp(log_u[rr, cc] - top)
    if total <= 0.0:
        return _NEG_INF
    return top + math.log(total)


@numba.njit(cache=True)
def _uphill(log_u: FloatGrid, r: float, c: float, r2: float, c2: float, p0: float) -> bool:
    return _segment_free(log_u, r, c, r2, c2) and potential(log_u, r2, c2) > p0


@numba.njit(cache=True)
def step(
    dirs: FloatGrid, log_u: FloatGrid, r: float, c: float, length: float
) -> tuple[float, float, bool]:
    """One step of eq. (7) from (r, c): ``p + length * V(p)``, kept inside free cells.

    A step is taken only if it stays in free cells and climbs the interpolated field, so
    a streamline can neither cut a wall's corner nor cycle. Otherwise it slides along
    the wall (the axis with the larger component first), and as a last resort moves to
    the centre of the highest neighbouring cell. Returns the new position and whether a
    step was possible (False only at the goal or a cell with nothing uphill).
    """
    p0 = potential(log_u, r, c)
    vr, vc = direction_at(dirs, log_u, r, c)
    if vr != 0.0 or vc != 0.0:
        r2 = r + length * vr
        c2 = c + length * vc
        if _uphill(log_u, r, c, r2, c2, p0):
            return r2, c2, True
        for k in range(2):
            along_rows = (abs(vr) >= abs(vc)) == (k == 0)
            comp = vr if along_rows else vc
            if comp == 0.0:
                continue
            sgn = 1.0 if comp > 0.0 else -1.0
            r2 = r + length * sgn if along_rows else r
            c2 = c if along_rows else c + length * sgn
            if _uphill(log_u, r, c, r2, c2, p0):
                return r2, c2, True
    h, w = log_u.shape
    ri = math.floor(r + 0.5)
    ci = math.floor(c + 0.5)
    if ri < 0 or ri >= h or ci < 0 or ci >= w:
        return r, c, False
    best = log_u[ri, ci]
    br = -1
    bc = -1
    for k in range(4):
        rr = ri + (1, -1, 0, 0)[k]
        cc = ci + (0, 0, 1, -1)[k]
        if 0 <= rr < h and 0 <= cc < w and log_u[rr, cc] > best:
            best = log_u[rr, cc]
            br = rr
            bc = cc
    if br < 0:
        return r, c, False
    return float(br), float(bc), True


@numba.njit(cache=True)
def reference_point(
    dirs: FloatGrid, log_u: FloatGrid, r: float, c: float, steps: int, length: float
) -> tuple[float, float]:
    """The reference point of eq. (7) iterated ``steps`` (delta-L) times from (r, c)."""
    for _ in range(steps):
        r, c, moved = step(dirs, log_u, r, c, length)
        if not moved:
            break
    return r, c


@numba.njit(cache=True)
def trace(
    dirs: FloatGrid,
    log_u: FloatGrid,
    goal_r: int,
    goal_c: int,
    r: float,
    c: float,
    max_steps: int,
) -> tuple[int, npt.NDArray[np.float64]]:
    """The delta-L = 1 streamline from (r, c): outcome code and the visited positions.

    It has reached the goal when it comes within one step of the goal's centre; the
    goal centre is then its last point.
    """
    path = np.empty((max_steps + 2, 2))
    path[0, 0] = r
    path[0, 1] = c
    if not _is_free(log_u, r, c):
        return BLOCKED_START, path[:1]
    n = 1
    for _ in range(max_steps):
        if (r - goal_r) ** 2 + (c - goal_c) ** 2 <= 1.0:
            path[n, 0] = goal_r
            path[n, 1] = goal_c
            return REACHED, path[: n + 1]
        r, c, moved = step(dirs, log_u, r, c, 1.0)
        if not moved:
            return STUCK, path[:n]
        path[n, 0] = r
        path[n, 1] = c
        n += 1
    return TOO_LONG, path[:n]


_VISIT_CAP = 1 << 16  # how many cell centres one streamline records for reuse


@numba.njit(cache=True, nogil=True, parallel=True)
def trace_outcomes(
    dirs: FloatGrid,
    log_u: FloatGrid,
    goal_r: int,
    goal_c: int,
    starts: npt.NDArray[np.int64],
    max_steps: int,
) -> npt.NDArray[np.int8]:
    """Outcome of the delta-L = 1 streamline from each start cell centre (rows of starts).

    A streamline that lands exactly on the centre of a cell already known to reach the
    goal follows the same deterministic path from there, so it is counted as reached;
    in corridors one pixel wide that makes tracing every cell cheap. Starts are traced
    in parallel chunks; sharing what is known only shortens work, so the outcomes do not
    depend on the order.
    """
    h, w = log_u.shape
    known = np.zeros((h, w), dtype=np.bool_)
    known[goal_r, goal_c] = True
    n = starts.shape[0]
    out = np.zeros(n, dtype=np.int8)
    chunks = min(n, 64)
    for chunk in numba.prange(chunks):
        visited = np.empty((min(max_steps + 1, _VISIT_CAP), 2), dtype=np.int64)
        for i in range(chunk * n // chunks, (chunk + 1) * n // chunks):
            out[i] = _outcome(dirs, log_u, goal_r, goal_c, starts[i], max_steps, known, visited)
    return out


@numba.njit(cache=True)
def _outcome(
    dirs: FloatGrid,
    log_u: FloatGrid,
    goal_r: int,
    goal_c: int,
    start: npt.NDArray[np.int64],
    max_steps: int,
    known: BoolGrid,
    visited: npt.NDArray[np.int64],
) -> int:
    r = float(start[0])
    c = float(start[1])
    if not _is_free(log_u, r, c):
        return BLOCKED_START
    nv = 0
    result = TOO_LONG
    for _ in range(max_steps):
        if r == math.floor(r) and c == math.floor(c):
            ri = int(r)
            ci = int(c)
            if known[ri, ci]:
                result = REACHED
                break
            if nv < visited.shape[0]:
                visited[nv, 0] = ri
                visited[nv, 1] = ci
                nv += 1
        if (r - goal_r) ** 2 + (c - goal_c) ** 2 <= 1.0:
            result = REACHED
            break
        r, c, moved = step(dirs, log_u, r, c, 1.0)
        if not moved:
            result = STUCK
            break
    if result == REACHED:
        for k in range(nv):
            known[visited[k, 0], visited[k, 1]] = True
    return result
