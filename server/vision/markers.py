"""Finding a fleet's UGVs in a camera frame by their ArUco markers: id, position, heading.

Each UGV carries one ``DICT_4X4_50`` marker on a white disc (``shared/markers.py``):
markers 0 to ``MAX_UGV_MARKER`` name UGVs, the marker's top edge (its corners 0 -> 1 in
OpenCV's order: top-left, top-right, bottom-right, bottom-left) faces the UGV's front.
One pass of OpenCV's ArUco detector over the grey frame finds every marker, corners
refined to sub-pixel (``CORNER_REFINE_SUBPIX``); for each:

- the position is where the square's diagonals (corners 0-2 and 1-3) cross: the
  projected centre, exact under perspective, where the corners' mean is not;
- the heading points from the middle of the bottom edge (corners 2, 3) to the middle of
  the top edge (corners 0, 1); image rows grow downward, so theta = atan2(-drow, dcol)
  (world frame: x right, y up, theta counter-clockwise from +x, DESIGN.md section 3);
- OpenCV puts a pixel's centre at integer coordinates, as ``GridGeometry`` does, so a
  corner's (x, y) is (col, row) as they are, and ``geometry.pixel_to_world`` gives the
  world position.

A detection is dropped when a side of its square is not within ``side_tolerance`` of
``marker_side_m`` in pixels (a misdetected blob, or a marker not carried by a UGV), or
its id names no UGV (the workspace's corner markers, 46 to 49). When one id is seen
twice (a hostile copy, or a misreading), the square whose size is closer to the
expected one is kept.
"""

from __future__ import annotations

import math
from collections.abc import Mapping, Sequence
from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from server.vision.localize import PoseEstimate
from shared.errors import BadImage
from shared.geometry import GridGeometry
from shared.markers import MARKER_BITS, MARKER_SIDE_M, MAX_UGV_MARKER, dictionary

_MODULES = MARKER_BITS + 2  # cells a side, the black border included


class MarkerParams(BaseModel):
    """What a UGV's marker looks like and how its corners are refined.

    ``side_tolerance``: each side of a detected square must be within this fraction of
    ``marker_side_m`` (in pixels at the frame's resolution). ``refine_window_modules``:
    the half-width of the sub-pixel corner search, in marker cells (OpenCV's
    ``relativeCornerRefinmentWinSize``); under one cell, so that the search sees the
    corner's border only, not the data cells inside it (OpenCV's default, 0.3, is a
    3 x 3 window at 640 x 480, and 4 times less precise there). ``pixels_per_cell``:
    how finely a candidate is resampled to read its bits (OpenCV's
    ``perspectiveRemovePixelPerCell``, default 4); 8 reads some turned markers that
    4 misses at 640 x 480.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    marker_side_m: float = Field(MARKER_SIDE_M, gt=0.0)
    side_tolerance: float = Field(0.25, gt=0.0, lt=1.0)
    refine_window_modules: float = Field(0.75, gt=0.0, le=2.0)
    pixels_per_cell: int = Field(8, ge=2, le=32)


@lru_cache(maxsize=16)
def _detector(
    refine: float, pixels_per_cell: int, min_rate: float, max_rate: float
) -> cv2.aruco.ArucoDetector:
    """The detector for one setting, built once (its ``detectMarkers`` keeps no state
    between calls)."""
    p = cv2.aruco.DetectorParameters()
    p.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    p.relativeCornerRefinmentWinSize = refine
    p.cornerRefinementWinSize = 16  # a cap only: the relative size governs
    p.perspectiveRemovePixelPerCell = pixels_per_cell
    # Perimeters as fractions of the image's larger side: only squares near a marker's
    # size are candidates, which also saves a third of the detector's time.
    p.minMarkerPerimeterRate = min_rate
    p.maxMarkerPerimeterRate = max_rate
    return cv2.aruco.ArucoDetector(dictionary(), p)


def detector_for(geometry: GridGeometry, params: MarkerParams) -> cv2.aruco.ArucoDetector:
    """The (cached) ArUco detector for markers of ``params``'s size in ``geometry``."""
    side_px = params.marker_side_m / geometry.resolution_m
    longest = max(geometry.width, geometry.height)
    lo, hi = 1.0 - params.side_tolerance, 1.0 + params.side_tolerance
    # OpenCV counts a candidate's contour points, down to 1/sqrt(2) of its perimeter
    # for a square at 45 degrees: hence the wide lower bound. Rounded, so that equal
    # geometries share one detector.
    return _detector(
        params.refine_window_modules,
        params.pixels_per_cell,
        round(max(0.5 * lo * 4 * side_px / longest, 1e-4), 6),
        round(1.1 * hi * 4 * side_px / longest, 6),
    )


def _diagonals_cross(q: npt.NDArray[np.float64]) -> tuple[float, float] | None:
    """Where the diagonals q0-q2 and q1-q3 of a quad cross, as (x, y); None if they are
    parallel or cross outside the quad (not a convex quad)."""
    d1, d2 = q[2] - q[0], q[3] - q[1]
    den = d1[0] * d2[1] - d1[1] * d2[0]  # cross(d1, d2)
    if abs(den) < 1e-9:
        return None
    w = q[1] - q[0]
    s = (w[0] * d2[1] - w[1] * d2[0]) / den
    t = (w[0] * d1[1] - w[1] * d1[0]) / den
    if not (0.0 < s < 1.0 and 0.0 < t < 1.0):
        return None
    return float(q[0, 0] + s * d1[0]), float(q[0, 1] + s * d1[1])


def _quad_area(q: npt.NDArray[np.float64]) -> float:
    x, y = q[:, 0], q[:, 1]
    return 0.5 * abs(float(np.dot(x, np.roll(y, -1)) - np.dot(y, np.roll(x, -1))))


HINT_REACH_M = 0.15
"""How far from its last sighting a marker is looked for first: 0.3 s at the UGV's top
speed, on top of its own half-diagonal."""


_GAP_PX = 8
_GAP_GREY = 128


def _window_px(geometry: GridGeometry, params: MarkerParams) -> int:
    half = params.marker_side_m / math.sqrt(2) + HINT_REACH_M
    return int(math.ceil(half / geometry.resolution_m))


def localize_markers(
    image: npt.NDArray[np.uint8],
    geometry: GridGeometry,
    params: MarkerParams | None = None,
    hints: Mapping[int, tuple[float, float]] | None = None,
) -> dict[int, PoseEstimate]:
    """Every UGV marker in ``image`` (BGR, or already grey), by marker id: its pose in
    the world frame, where its centre lies in the image and its square's area in px.

    ``hints`` (marker to its last (row, col)) make it look in a small window around
    each first, and over the whole frame only when one of them is not there (a UGV
    that moved far, or was hidden): a fleet's frame then costs a few windows, not the
    frame. Without hints, the whole frame. An empty dict when no UGV's marker is in
    view; BadImage if ``image`` is not the workspace's size.
    """
    params = params or MarkerParams()
    if image.ndim not in (2, 3) or image.shape[:2] != (geometry.height, geometry.width):
        raise BadImage(
            f"frame of shape {image.shape} does not match the "
            f"{geometry.width}x{geometry.height} workspace"
        )
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    half = _window_px(geometry, params)
    size = 2 * half + 1
    h, w = gray.shape
    if hints and size < min(h, w):
        # The windows side by side in one strip, a gap of plain grey between them: one
        # detector call for them all (each call has a fixed cost of its own).
        step = size + _GAP_PX
        strip = np.full((size, step * len(hints)), _GAP_GREY, np.uint8)
        origins = []
        for k, (row, col) in enumerate(hints.values()):
            r0 = min(max(int(row) - half, 0), h - size)
            c0 = min(max(int(col) - half, 0), w - size)
            strip[:, k * step : k * step + size] = gray[r0 : r0 + size, c0 : c0 + size]
            origins.append((c0, r0))
        shape = GridGeometry(strip.shape[0], strip.shape[1], geometry.resolution_m)
        corners, ids, _ = detector_for(shape, params).detectMarkers(strip)
        quads: list[npt.NDArray[np.float64]] = []
        marks: list[int] = []
        for quad, raw in zip(corners, () if ids is None else ids.reshape(-1), strict=False):
            q = np.asarray(quad, np.float64).reshape(4, 2)
            tile = int(q[:, 0].mean() // step)
            if not 0 <= tile < len(origins) or q[:, 0].max() >= tile * step + size:
                continue  # across a gap: not a marker inside one window
            c0, r0 = origins[tile]
            quads.append(q + np.array([c0 - tile * step, r0]))
            marks.append(int(raw))
        found = _poses(quads, marks, geometry, params)
        if set(hints) <= set(found):
            return found
    corners, ids, _ = detector_for(geometry, params).detectMarkers(gray)
    if ids is None or len(corners) == 0:
        return {}
    return _poses(
        [np.asarray(q, np.float64).reshape(4, 2) for q in corners],
        [int(i) for i in ids.reshape(-1)],
        geometry,
        params,
    )


def _poses(
    quads: Sequence[npt.NDArray[np.float64]],
    marks: Sequence[int],
    geometry: GridGeometry,
    params: MarkerParams,
) -> dict[int, PoseEstimate]:
    """The poses of detected squares (corners as (x, y) = (col, row) in the frame)."""
    expected = params.marker_side_m / geometry.resolution_m
    lo, hi = (1.0 - params.side_tolerance) * expected, (1.0 + params.side_tolerance) * expected
    found: dict[int, tuple[float, PoseEstimate]] = {}
    for q, marker in zip(quads, marks, strict=True):
        if not 0 <= marker <= MAX_UGV_MARKER:
            continue
        sides = np.linalg.norm(np.roll(q, -1, axis=0) - q, axis=1)
        if not (bool(np.all(sides >= lo)) and bool(np.all(sides <= hi))):
            continue
        centre = _diagonals_cross(q)
        if centre is None:
            continue
        col, row = centre
        top, bottom = (q[0] + q[1]) / 2, (q[2] + q[3]) / 2
        theta = math.atan2(-(top[1] - bottom[1]), top[0] - bottom[0])  # rows grow downward
        x, y = geometry.pixel_to_world(row, col)
        misfit = abs(math.log(float(sides.mean()) / expected))
        if marker in found and found[marker][0] <= misfit:
            continue
        found[marker] = (misfit, PoseEstimate(x, y, theta, row, col, _quad_area(q)))
    return {marker: found[marker][1] for marker in sorted(found)}
