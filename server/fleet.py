"""A fleet under one camera: every UGV seen in one pass over the frame, and each UGV an
obstacle for the others, with a rule that keeps two of them from standing forever.

This is pure core, shared by the server's frame loop and the virtual-time harness (so
that a fleet experiment is about the deployed code):

* :func:`locate` finds every UGV's marker in a frame at once (``shared.markers``); a
  UGV that carries none is left to the Navigator's own disc localizer (one UGV only).
* :func:`peers_of` says what each UGV's Navigator needs to know of the others: where
  each was seen, the command the server last sent it (so its motion is predicted from
  what it was told to do, better than an unknown mover's from its past), whether it is
  under way, and the rest of its way to its goal.
* :func:`peer_block` turns the others into configuration-space obstacles: each one's
  disc, swept along the arc its last command drives over the horizon, grown by this
  UGV's radius and margin.

**The yielding rule (no deadlock).** Priority goes by id in natural order (``ugv2``
before ``ugv10``); the lower id has the higher priority. A UGV with no way to its goal
that would have one without the other UGVs *yields* if any of those under way has a
higher priority: it drives to the nearest place (by the way there, not as the crow
flies) clear of every higher-priority UGV's disc and of the rest of its way, and
waits there (``yielding``) until a way to its own goal exists that keeps clear of them
too. A UGV blocked only by lower-priority ones waits (``blocked``), and its way is then
reserved: each lower-priority UGV goes on only along a way clear of the rest of the
waiting one's way, and yields if it has none. (Without the reservation, whichever of
two UGVs heading into one passage lost its way first would wait, and the lower one,
finding a way round the higher one standing outside, would go first.) The
highest-priority UGV never yields, so among any set of UGVs that block each other one
always moves; a yielding UGV keeps out of the higher one's way, so the higher one is
never blocked by it for long. What the rule cannot resolve: a UGV parked (arrived, or
idle) in a passage is a static obstacle, and the one that needs the passage waits until
``blocked_wait_s`` and gives up.
"""

from __future__ import annotations

import math
import re
from collections.abc import Sequence
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
import skfmm

from server.planning.live import field_factor, pool_free
from server.vision.localize import PoseEstimate, UGVNotFound
from server.vision.obstacles import Disc
from shared.geometry import GridGeometry
from shared.limits import too_coarse_for_markers

BoolGrid = npt.NDArray[np.bool_]
Priority = tuple[tuple[int, int | str], ...]
PREDICT_STEP_S = 0.1  # the arc a peer's command drives is sampled this often
# A yielding UGV waits this much farther from the other's way than the other's planner
# needs: its own goal tolerance, the other's tracking error, and the sweep of its
# predicted motion, so that where it waits never blocks the way it cleared.
YIELD_MARGIN_M = 0.10
# The guard (:func:`closing_in`) keeps the discs this far apart beyond touching: pose
# noise of a few px, and no more, since plans keep them apart by the planning margin.
GUARD_MARGIN_M = 0.02
GUARD_STEP_S = 0.05  # the guard compares the two courses this often
_SHIFT = 4  # cv2 drawing at 1/16 px
SIMPLIFY_PX = 0.5  # how far a stroked way's polyline may stray from its points


def priority_key(ugv_id: str) -> Priority:
    """Natural order of ids: digit runs compare as numbers (``ugv2`` < ``ugv10``)."""
    parts = re.findall(r"\d+|\D+", ugv_id)
    return tuple((0, int(p)) if p.isdigit() else (1, p) for p in parts)


@dataclass(frozen=True)
class Peer:
    """Another UGV, as one UGV's Navigator sees it (world frame, SI units)."""

    ugv_id: str
    x: float
    y: float
    theta: float
    linear_x: float  # the command the server last sent it
    angular_z: float
    radius_m: float
    active: bool  # pursuing a goal: it will move, and may yield
    path: npt.NDArray[np.float64] | None = None  # the rest of its way, (N, 2) xy
    waiting: bool = False  # blocked: it waits for a way to its goal to open

    @property
    def priority(self) -> Priority:
        return priority_key(self.ugv_id)


def _course(
    x: float, y: float, theta: float, v: float, w: float, times: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Where a unicycle at (x, y, theta) driving (v, w) is at each of ``times``: (N, 2)."""
    if abs(w) < 1e-6:
        return np.stack([x + v * times * math.cos(theta), y + v * times * math.sin(theta)], 1)
    th = theta + w * times
    return np.stack(
        [x + v / w * (np.sin(th) - math.sin(theta)), y - v / w * (np.cos(th) - math.cos(theta))],
        1,
    )


def closing_in(
    me: tuple[float, float, float],
    command: tuple[float, float],
    radius_m: float,
    peers: Sequence[Peer],
    horizon_s: float,
) -> tuple[str, ...]:
    """The peers that driving ``command`` (v, w) from ``me`` for ``horizon_s`` would
    bring this UGV within reach of, nearer than stopping would: the guard that holds a
    UGV whatever its plan says.

    Plans keep the UGVs apart, but a plan is only as new as the last re-solve, and on a
    busy machine re-solves lag by a second or more: two UGVs may then follow plans made
    before they saw each other, and drive into each other. This check is cheap (no
    re-solve), so the frame loop makes it for every command. Each peer is taken both
    keeping its last command and stopping at once, since it may be held too; reach is
    the two radii and :data:`GUARD_MARGIN_M`. Stopping is never refused.
    """
    x, y, theta = me
    held: list[str] = []
    mine: npt.NDArray[np.float64] | None = None
    for peer in peers:
        reach = radius_m + peer.radius_m + GUARD_MARGIN_M
        closing_speed = abs(command[0]) + abs(peer.linear_x)
        if math.hypot(peer.x - x, peer.y - y) - closing_speed * horizon_s >= reach:
            continue  # too far to come within reach whatever either does: the common case
        if mine is None:
            steps = max(1, math.ceil(horizon_s / GUARD_STEP_S))
            times = np.linspace(0.0, horizon_s, steps + 1)
            mine = _course(x, y, theta, command[0], command[1], times)
        for v, w in ((peer.linear_x, peer.angular_z), (0.0, 0.0)):
            theirs = _course(peer.x, peer.y, peer.theta, v, w, times)
            driving = float(np.hypot(*(mine - theirs).T).min())
            stopping = float(np.hypot(theirs[:, 0] - x, theirs[:, 1] - y).min())
            if driving < reach and driving < stopping - 1e-6:
                held.append(peer.ugv_id)
                break
    return tuple(held)


def predict(peer: Peer, horizon_s: float) -> list[tuple[float, float]]:
    """Where ``peer`` is over ``horizon_s`` if it drives its last command: the unicycle
    arc from its pose, sampled every :data:`PREDICT_STEP_S` (the first point is now)."""
    if abs(peer.linear_x) <= 1e-4:
        return [(peer.x, peer.y)]  # standing (or turning on the spot): where it stands
    steps = max(1, math.ceil(horizon_s / PREDICT_STEP_S))
    times = np.linspace(0.0, horizon_s, steps + 1)
    arc = _course(peer.x, peer.y, peer.theta, peer.linear_x, peer.angular_z, times)
    return [(float(x), float(y)) for x, y in arc]


def _stroke(
    canvas: npt.NDArray[np.uint8],
    points: Sequence[tuple[float, float]] | npt.NDArray[np.float64],
    geometry: GridGeometry,
    radius_m: float,
) -> None:
    """Paint every cell within ``radius_m`` of the polyline through ``points``."""
    k = 1 << _SHIFT
    xy = np.asarray(points, np.float64).reshape(-1, 2)
    s = geometry.resolution_m
    cols, rows = xy[:, 0] / s - 0.5, geometry.height - xy[:, 1] / s - 0.5  # world_to_pixel
    pts = (np.column_stack((cols, rows)) * k).round().astype(np.int32)
    radius = radius_m / s
    if len(pts) > 2:
        # A way has a point per cell: a disc at each costs tens of ms. Its corners do
        # as well, the polyline through them straying at most SIMPLIFY_PX from it, so
        # the stroke is that much wider.
        corners = cv2.approxPolyDP(pts.reshape(-1, 1, 2), SIMPLIFY_PX * k, False)
        pts = np.asarray(corners, np.int32).reshape(-1, 2)
        radius += SIMPLIFY_PX
    for p in pts:
        cv2.circle(
            canvas, (int(p[0]), int(p[1])), int(round(radius * k)), 1, -1, cv2.LINE_8, _SHIFT
        )
    if len(pts) > 1:
        # A line as thick as the discs joins them (its ends are the discs).
        thickness = max(1, int(round(2 * radius)))
        cv2.polylines(canvas, [pts], False, 1, thickness, cv2.LINE_8, _SHIFT)


def peer_block(
    peers: Sequence[Peer],
    geometry: GridGeometry,
    horizon_s: float,
    grow_m: float,
    me: tuple[float, float] | None = None,
    goal: tuple[float, float] | None = None,
) -> BoolGrid:
    """The cells the ``peers`` block for a UGV ``grow_m`` in radius (its body and
    margin): each peer's disc along its predicted arc, grown by ``grow_m``.

    Cells within ``grow_m`` of ``me`` (this UGV's own position) are left free when the
    bodies do not overlap there, so that a UGV close to another still has a start cell
    and its field (zero on the peer) drives it away. A peer under way that stands on
    this UGV's ``goal`` is not an obstacle until it has left it (it is leaving: two UGVs
    that swap places would otherwise each wait for the other's goal to clear)."""
    canvas = np.zeros((geometry.height, geometry.width), np.uint8)
    for peer in peers:
        if (
            goal is not None
            and peer.active
            and math.dist(goal, (peer.x, peer.y)) <= peer.radius_m + grow_m
        ):
            continue
        _stroke(canvas, predict(peer, horizon_s), geometry, peer.radius_m + grow_m)
    if me is not None and canvas.any():
        pocket = np.zeros_like(canvas)
        _stroke(pocket, [me], geometry, grow_m * 0.5)
        canvas[pocket.astype(bool)] = 0
    return canvas.astype(bool)


def keep_out(peers: Sequence[Peer], geometry: GridGeometry, grow_m: float) -> BoolGrid:
    """What a yielding UGV keeps clear of: each peer's disc and the rest of its way,
    grown by the peer's radius and ``grow_m``."""
    canvas = np.zeros((geometry.height, geometry.width), np.uint8)
    for peer in peers:
        way = np.array([[peer.x, peer.y]])
        if peer.path is not None and len(peer.path):
            way = np.vstack((way, np.asarray(peer.path, np.float64).reshape(-1, 2)))
        _stroke(canvas, way, geometry, peer.radius_m + grow_m + YIELD_MARGIN_M)
    return canvas.astype(bool)


def remaining(
    path: npt.NDArray[np.float64] | None, x: float, y: float
) -> npt.NDArray[np.float64] | None:
    """The part of ``path`` from its point nearest (x, y) on: the rest of the way."""
    if path is None or len(path) == 0:
        return None
    nearest = int(np.argmin(np.hypot(path[:, 0] - x, path[:, 1] - y)))
    return path[nearest:]


def _coarse(geometry: GridGeometry) -> tuple[int, GridGeometry]:
    k = field_factor(geometry.resolution_m)
    return k, GridGeometry(geometry.height // k, geometry.width // k, geometry.resolution_m * k)


def _cell(geometry: GridGeometry, xy: tuple[float, float]) -> tuple[int, int] | None:
    row, col = geometry.world_to_pixel(*xy)
    r, c = int(round(row)), int(round(col))
    if 0 <= r < geometry.height and 0 <= c < geometry.width:
        return r, c
    return None


def reachable(
    free: BoolGrid,
    geometry: GridGeometry,
    start_xy: tuple[float, float],
    goal_xy: tuple[float, float],
) -> bool:
    """Whether ``free`` joins start and goal, on the live field's coarse grid (4-connected,
    as the field's stencil is): a cheap test of whether a way exists."""
    k, coarse = _coarse(geometry)
    grid = pool_free(free, k)
    start, goal = _cell(coarse, start_xy), _cell(coarse, goal_xy)
    if start is None or goal is None or not grid[goal]:
        return False
    grid = grid.copy()
    grid[start] = True  # the UGV stands where it stands
    _, labels = cv2.connectedComponents(grid.astype(np.uint8), connectivity=4)
    return bool(labels[start] == labels[goal])


def yield_point(
    free: BoolGrid, geometry: GridGeometry, start_xy: tuple[float, float], avoid: BoolGrid
) -> tuple[float, float] | None:
    """The nearest place, by the way there through ``free``, that is free and clear of
    ``avoid``; None when none can be reached. On the coarse grid (a coarse cell is free
    only when all its pixels are, so the point is a valid goal on ``free``)."""
    k, coarse = _coarse(geometry)
    passable = pool_free(free, k)
    target = pool_free(free & ~avoid, k)
    start = _cell(coarse, start_xy)
    if start is None or not target.any():
        return None
    passable = passable.copy()
    passable[start] = True
    phi = np.ones(passable.shape)
    phi[start] = -1.0
    try:
        dist = skfmm.distance(np.ma.MaskedArray(phi, ~passable), dx=coarse.resolution_m)
    except ValueError:  # no zero contour reachable: the start is walled in
        return None
    d = np.ma.filled(dist, np.inf).astype(np.float64)
    d[~target] = np.inf
    if target[start]:
        d[start] = 0.0
    best = int(np.argmin(d))
    if not math.isfinite(d.flat[best]):
        return None
    r, c = divmod(best, coarse.width)
    return coarse.pixel_to_world(r, c)


def located_disc(pose: PoseEstimate, geometry: GridGeometry, radius_m: float) -> Disc:
    return Disc(pose.row, pose.col, radius_m / geometry.resolution_m)


Seen = PoseEstimate | UGVNotFound | None


def locate(
    markers: dict[str, int | None],
    image: npt.NDArray[np.uint8],
    geometry: GridGeometry,
    hints: dict[int, tuple[float, float]] | None = None,
) -> dict[str, Seen]:
    """Every UGV in ``image`` in one pass: by the marker each carries (``markers``: id to
    marker), looked for first where ``hints`` (marker to its last (row, col)) say. A UGV
    with no marker gets None: its Navigator looks for the disc marking."""
    from server.vision.markers import localize_markers

    wanted = {m for m in markers.values() if m is not None}
    if hints is not None and not wanted <= set(hints):
        hints = None  # one is not known yet: the whole frame anyway
    found = localize_markers(image, geometry, hints=hints) if wanted else {}
    out: dict[str, Seen] = {}
    for ugv_id, marker in markers.items():
        if marker is None:
            out[ugv_id] = None
        elif marker in found:
            out[ugv_id] = found[marker]
        else:
            out[ugv_id] = UGVNotFound(
                f"marker {marker} of UGV {ugv_id!r} is not in view" + _too_coarse(geometry)
            )
    return out


def _too_coarse(geometry: GridGeometry) -> str:
    # The one rule, shared with the scenario files (which refuse such a fleet at load).
    said = too_coarse_for_markers(geometry)
    return "" if said is None else f"; {said}"
