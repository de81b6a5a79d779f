"""A real camera's calibration: from its image to the top-down workspace image the server
wants (``docs/camera.md``). Pure: it reads and writes nothing itself.

A calibration file is JSON::

    {"size_m": [4.0, 3.0], "pixels": [320, 240], "camera_pixels": [640, 480],
     "points": [{"pixel": [u, v], "world": [x, y]}, ...]}

* ``points``: 4 to 64 pairs, each a position in the camera's image, ``pixel`` = (u, v)
  in OpenCV's convention (u to the right, v down, the centre of the top-left pixel at
  (0, 0)), and where that is in the workspace, ``world`` = (x, y) in meters (the world
  frame of DESIGN.md: origin at the workspace's bottom-left corner, x right, y up). No
  three of the first four spread-out points may lie on a line, in either set, and the
  world points must lie on the workspace (edges included).
* ``size_m``: the workspace's (x, y) extent, default [4.0, 3.0]; it must agree with the
  server's ``ISPACE_SERVER_WORKSPACE_WIDTH_M`` and ``_HEIGHT_M``.
* ``pixels``: (width, height) of the rectified image that goes to the server, default
  [320, 240] (the reference setup, 1.25 cm a pixel). Pixels must be square: ``pixels``
  must have the aspect of ``size_m`` (to 1 %). At most the server's default pixel cap
  (``shared.limits.MAX_WORKSPACE_PIXELS``, 1280 x 1024), which refuses larger frames.
* ``camera_pixels`` (optional): (width, height) of the camera images the ``pixel``
  positions are in. When given, an image of another size is refused: a camera switched
  to another resolution needs a new calibration.

:meth:`Calibration.homography` maps camera pixels to rectified pixels, and
:meth:`Calibration.rectify` warps a camera image with it. The rectified image's pixel
(row, col) has its centre at x = (col + 0.5) s, y = (H - row - 0.5) s
(:class:`shared.geometry.GridGeometry`): the workspace's outer edges are the image's
outer pixel edges. One homography corrects the camera's position and tilt (a plane seen
in perspective), not lens distortion, and only for points on the floor's plane.

:func:`calibrate_from_markers` finds the four ArUco corner markers
(``shared.markers.CORNER_MARKERS``) in a snapshot and makes the calibration from their
centres.
"""

from __future__ import annotations

import itertools
import json
import math
from collections.abc import Sequence
from pathlib import Path
from typing import Annotated, Any

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field, PrivateAttr, ValidationError

from shared.errors import InvalidParameter
from shared.files import parse_json, read_input
from shared.geometry import GridGeometry
from shared.limits import MAX_WORKSPACE_PIXELS
from shared.markers import CORNER_MARKERS, DICTIONARY_NAME, dictionary, marker_cells

Image = npt.NDArray[np.uint8]
Matrix = npt.NDArray[np.float64]

DEFAULT_SIZE_M = (4.0, 3.0)
DEFAULT_PIXELS = (320, 240)
# The default centre of each corner marker: this far in from both edges at its corner.
DEFAULT_MARKER_INSET_M = 0.10
CORNER_NAMES = ("bottom-left", "bottom-right", "top-right", "top-left")
MAX_POINTS = 64
MAX_FILE_BYTES = 1024 * 1024
# Points whose spread across a line is under this fraction of their extent are "on a line".
COLLINEAR_FRACTION = 0.01
# The world points may lie this far (m) outside the workspace: rounding in a file.
WORLD_SLACK_M = 1e-6

Finite = Annotated[float, Field(allow_inf_nan=False)]
Coordinate = Annotated[float, Field(ge=-1e5, le=1e5, allow_inf_nan=False)]
Length = Annotated[float, Field(gt=0.0, le=1000.0, allow_inf_nan=False)]
Side = Annotated[int, Field(ge=8, le=8192)]


class PointPair(BaseModel):
    """A position in the camera's image (u, v px) and where it is in the world (x, y m)."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    pixel: tuple[Coordinate, Coordinate]
    world: tuple[Coordinate, Coordinate]


class Calibration(BaseModel):
    """Point pairs from a camera's image to the workspace, and the homography they give.

    Building one checks it (:class:`InvalidParameter` naming the problem): enough
    points, not on a line, on the workspace, in the same order around it in the image
    as in the world, and a workspace the camera's view covers without a horizon in it.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    size_m: tuple[Length, Length] = DEFAULT_SIZE_M
    pixels: tuple[Side, Side] = DEFAULT_PIXELS
    camera_pixels: tuple[Side, Side] | None = None
    points: tuple[PointPair, ...] = Field(min_length=1, max_length=MAX_POINTS)

    _homography: Matrix = PrivateAttr()
    _rms_px: float = PrivateAttr()
    _levels: int = PrivateAttr()
    _scales: tuple[float, float] = PrivateAttr()

    def model_post_init(self, context: Any, /) -> None:
        width, height = self.pixels
        if width * height > MAX_WORKSPACE_PIXELS:
            raise InvalidParameter(
                f"pixels {width} x {height} is {width * height} px; the server plans on at "
                f"most {MAX_WORKSPACE_PIXELS} px by default (ISPACE_SERVER_MAX_WORKSPACE_PIXELS) "
                "and refuses every larger frame: 1280 x 960 at most for a 4 x 3 m workspace"
            )
        geometry = self.geometry  # refuses non-square pixels
        if len(self.points) < 4:
            raise InvalidParameter(
                f"a calibration needs at least 4 point pairs (a homography has 8 degrees of "
                f"freedom); this one has {len(self.points)}"
            )
        src = np.array([p.pixel for p in self.points], np.float64)
        world = np.array([p.world for p in self.points], np.float64)
        width_m, height_m = self.size_m
        for p in self.points:
            x, y = p.world
            if not (
                -WORLD_SLACK_M <= x <= width_m + WORLD_SLACK_M
                and -WORLD_SLACK_M <= y <= height_m + WORLD_SLACK_M
            ):
                raise InvalidParameter(
                    f"calibration point world {list(p.world)} is off the {width_m} x "
                    f"{height_m} m workspace (x from 0 to {width_m}, y from 0 to {height_m})"
                )
        _check_spread(src, "pixel", "px")
        _check_spread(world, "world", "m")
        dst = _world_to_rectified(world, geometry)
        found, _ = cv2.findHomography(src.reshape(-1, 1, 2), dst.reshape(-1, 1, 2), 0)
        if found is None:
            raise InvalidParameter(
                "the calibration's points give no homography: they are degenerate"
            )
        H: Matrix = np.asarray(found, np.float64)
        if not np.all(np.isfinite(H)) or abs(float(np.linalg.det(H))) < 1e-12:
            raise InvalidParameter(
                "the calibration's points give no homography: they are degenerate"
            )
        if abs(H[2, 2]) > 1e-12:
            H = H / H[2, 2]
        # The floor must lie on one side of the camera's horizon: the points (seen), and
        # the workspace's corners (mapped back into the camera), all in front of it.
        w_points = H[2, 0] * src[:, 0] + H[2, 1] * src[:, 1] + H[2, 2]
        Hinv: Matrix = np.asarray(np.linalg.inv(H), np.float64)
        corners = _rectified_corners(geometry)
        w_corners = Hinv[2, 0] * corners[:, 0] + Hinv[2, 1] * corners[:, 1] + Hinv[2, 2]
        if not (np.all(w_points > 0) or np.all(w_points < 0)):
            raise InvalidParameter(
                "the calibration's points are not in the same order around the workspace "
                "in the image as in the world (are two of them swapped?)"
            )
        if not (np.all(w_corners > 0) or np.all(w_corners < 0)):
            raise InvalidParameter(
                "with this calibration part of the workspace lies beyond the camera's "
                "horizon: the points do not describe a floor seen by this camera"
            )
        self._homography = H
        self._rms_px = _rms(_apply(H, src), dst)
        self._scales = _local_scales(Hinv, geometry)
        self._levels = _pyramid_levels(self._scales[0])

    # -- reading and writing --------------------------------------------------------
    @classmethod
    def from_json(cls, text: str | bytes, where: str = "the calibration") -> Calibration:
        """The calibration in ``text`` (a file's contents); InvalidParameter saying what
        is wrong, and ``where`` (the file's name), otherwise."""
        try:
            raw = parse_json(text, "a calibration")
        except InvalidParameter as err:
            raise InvalidParameter(f"{where}: {err}") from None
        try:
            return cls.model_validate(raw)
        except ValidationError as exc:
            first = exc.errors()[0]
            loc = ".".join(str(p) for p in first.get("loc", ())) or "the file"
            raise InvalidParameter(
                f"{where}: {loc}: {first.get('msg')} (a calibration is "
                '{"size_m": [X, Y], "pixels": [W, H], "points": [{"pixel": [u, v], '
                '"world": [x, y]}, ...]})'
            ) from None
        except InvalidParameter as exc:
            raise InvalidParameter(f"{where}: {exc}") from None

    def to_json(self) -> str:
        """The file's text: one line a key, and one a point pair."""
        data = self.model_dump(mode="json", exclude_none=True)
        lines = [f"  {json.dumps(k)}: {json.dumps(v)}," for k, v in data.items() if k != "points"]
        points = ",\n".join(f"    {json.dumps(p)}" for p in data["points"])
        return "{\n" + "\n".join(lines) + '\n  "points": [\n' + points + "\n  ]\n}\n"

    # -- what it does ---------------------------------------------------------------
    @property
    def geometry(self) -> GridGeometry:
        """The rectified image's geometry: its size and the side of its pixels."""
        width, height = self.pixels
        return GridGeometry.from_workspace_size(height, width, self.size_m)

    def homography(self) -> Matrix:
        """The 3 x 3 homography from camera pixels (u, v, 1) to rectified pixels (col,
        row, 1), both with pixel centres at integers (OpenCV's convention). Fitted by
        least squares (``cv2.findHomography``, all points) when there are more than 4
        points; exact for 4."""
        return self._homography.copy()

    @property
    def reprojection_rms_px(self) -> float:
        """How far the points' pixels land from their world positions through the
        homography, RMS in rectified pixels: 0 for 4 points, the fit's residual beyond."""
        return self._rms_px

    @property
    def camera_px_per_pixel(self) -> tuple[float, float]:
        """How finely the camera sees the workspace: the least and the greatest number
        of camera pixels across one rectified pixel, anywhere on the workspace (in any
        direction). Under 1, part of the workspace is seen coarser than the rectified
        image's pixels: there the rectified image is interpolated, not seen."""
        return self._scales

    def camera_to_world(self, u: float, v: float) -> tuple[float, float]:
        """Where a camera pixel (on the floor's plane) is in the world, meters."""
        col, row = _apply(self._homography, np.array([[u, v]], np.float64))[0]
        return self.geometry.pixel_to_world(float(row), float(col))

    def world_to_camera(self, x: float, y: float) -> tuple[float, float]:
        """Where a world point (on the floor) is in the camera's image, (u, v) px."""
        row, col = self.geometry.world_to_pixel(x, y)
        inverse: Matrix = np.asarray(np.linalg.inv(self._homography), np.float64)
        u, v = _apply(inverse, np.array([[col, row]], np.float64))[0]
        return float(u), float(v)

    def rectify(self, image: Image) -> Image:
        """The camera image warped to the top-down workspace image (``pixels`` in size):
        bilinear, after a Gaussian pyramid's halvings where the camera sees the floor at
        more than twice the rectified resolution everywhere (so that it does not alias);
        outside the camera's view the image's border is repeated."""
        if image.ndim not in (2, 3) or image.size == 0:
            raise InvalidParameter(f"a camera image must be a 2-D image, not {image.shape}")
        height, width = image.shape[:2]
        if self.camera_pixels is not None and (width, height) != tuple(self.camera_pixels):
            cw, ch = self.camera_pixels
            raise InvalidParameter(
                f"the camera's image is {width} x {height} px, but the calibration was made "
                f"for {cw} x {ch} px: calibrate again at this resolution"
            )
        H = self._homography
        for _ in range(self._levels):
            image = np.asarray(cv2.pyrDown(image), np.uint8)
            # A pixel centre (u', v') of the halved image is (2u' + 0.5, 2v' + 0.5).
            H = H @ np.array([[2.0, 0.0, 0.5], [0.0, 2.0, 0.5], [0.0, 0.0, 1.0]])
        out = cv2.warpPerspective(
            image, H, tuple(self.pixels), flags=cv2.INTER_LINEAR, borderMode=cv2.BORDER_REPLICATE
        )
        return np.asarray(out, np.uint8)


def load_calibration(path: Path) -> Calibration:
    """The calibration file at ``path``; UnreadableInput or InvalidParameter, naming the
    file and the problem, otherwise."""
    return Calibration.from_json(read_input(path, "a calibration file", MAX_FILE_BYTES), str(path))


def corner_marker_positions(
    size_m: tuple[float, float] = DEFAULT_SIZE_M, inset_m: float = DEFAULT_MARKER_INSET_M
) -> tuple[tuple[float, float], ...]:
    """The world positions of the four corner markers' centres (bottom-left,
    bottom-right, top-right, top-left, as ``CORNER_MARKERS``): ``inset_m`` in from both
    edges at each corner."""
    w, h = size_m
    if not 0 <= 2 * inset_m < min(w, h):
        raise InvalidParameter(
            f"a corner marker inset of {inset_m} m does not fit a {w} x {h} m workspace"
        )
    d = inset_m
    return ((d, d), (w - d, d), (w - d, h - d), (d, h - d))


def find_corner_markers(image: Image) -> dict[int, npt.NDArray[np.float64]]:
    """The ArUco markers of ``DICT_4X4_50`` found in ``image``: id -> its four corners
    (4 x 2, u v px, OpenCV's order: the marker's top-left, top-right, bottom-right,
    bottom-left), refined to sub-pixel. A marker seen twice is refused."""
    gray = image if image.ndim == 2 else cv2.cvtColor(image, cv2.COLOR_BGR2GRAY)
    params = cv2.aruco.DetectorParameters()
    params.cornerRefinementMethod = cv2.aruco.CORNER_REFINE_SUBPIX
    detector = cv2.aruco.ArucoDetector(dictionary(), params)
    corners, ids, _ = detector.detectMarkers(gray)
    found: dict[int, npt.NDArray[np.float64]] = {}
    if ids is None:
        return found
    for quad, marker in zip(corners, np.asarray(ids).ravel(), strict=True):
        key = int(marker)
        if key in found:
            raise InvalidParameter(
                f"marker {key} is seen twice in the snapshot: print each corner marker once"
            )
        found[key] = np.asarray(quad, np.float64).reshape(4, 2)
    return found


def marker_centre(quad: npt.NDArray[np.float64]) -> tuple[float, float]:
    """The centre of a square seen in perspective: where its diagonals cross (the mean
    of the corners is off the centre under perspective)."""
    p0, p1, p2, p3 = quad
    d1, d2 = p2 - p0, p3 - p1
    denom = d1[0] * d2[1] - d1[1] * d2[0]
    if abs(denom) < 1e-9:
        mean = quad.mean(axis=0)
        return float(mean[0]), float(mean[1])
    t = ((p1[0] - p0[0]) * d2[1] - (p1[1] - p0[1]) * d2[0]) / denom
    centre = p0 + t * d1
    return float(centre[0]), float(centre[1])


def calibrate_from_markers(
    image: Image,
    size_m: tuple[float, float] = DEFAULT_SIZE_M,
    pixels: tuple[int, int] = DEFAULT_PIXELS,
    corner_positions: Sequence[tuple[float, float]] | None = None,
    inset_m: float = DEFAULT_MARKER_INSET_M,
) -> Calibration:
    """The calibration from a snapshot of the workspace with the four corner markers
    (``CORNER_MARKERS``, ``DICT_4X4_50`` ids 46 to 49: bottom-left, bottom-right,
    top-right, top-left) lying on the floor: each marker's centre in the image paired
    with its world position, by default ``inset_m`` (0.10 m) in from both edges at its
    corner; ``corner_positions`` gives the four centres' (x, y) in that order instead.
    InvalidParameter names a marker that is missing."""
    if corner_positions is None:
        positions = corner_marker_positions(size_m, inset_m)
    else:
        positions = tuple((float(x), float(y)) for x, y in corner_positions)
        if len(positions) != 4:
            raise InvalidParameter(
                f"corner_positions needs the 4 markers' centres, not {len(positions)}"
            )
    found = find_corner_markers(image)
    missing = [
        f"{marker} ({name})"
        for marker, name in zip(CORNER_MARKERS, CORNER_NAMES, strict=True)
        if marker not in found
    ]
    if missing:
        seen = sorted(found)
        raise InvalidParameter(
            f"the snapshot does not show corner marker{'s' if len(missing) > 1 else ''} "
            f"{', '.join(missing)} of {DICTIONARY_NAME}; markers seen: {seen or 'none'}. "
            "Each must lie flat, whole and unobstructed in view (docs/camera.md)"
        )
    height, width = image.shape[:2]
    points = [
        PointPair(pixel=marker_centre(found[marker]), world=xy)
        for marker, xy in zip(CORNER_MARKERS, positions, strict=True)
    ]
    return Calibration(
        size_m=size_m, pixels=pixels, camera_pixels=(width, height), points=tuple(points)
    )


def marker_sheet(marker: int, side_px: int = 600) -> Image:
    """A printable image of ``marker``: its square about ``side_px`` on a side with a
    white quiet zone of one cell around it, and below that a caption naming it."""
    cells = marker_cells(marker)
    n = cells.shape[0]
    cell = max(side_px // n, 1)
    square = cv2.resize(cells, (cell * n, cell * n), interpolation=cv2.INTER_NEAREST)
    margin = cell
    lines = [f"{DICTIONARY_NAME} id {marker}"]
    if marker in CORNER_MARKERS:
        lines.append(f"{CORNER_NAMES[CORNER_MARKERS.index(marker)]} corner")
    line_px = cell if side_px >= 120 else 0
    width = n * cell + 2 * margin
    text_top = n * cell + 2 * margin  # below the quiet zone
    out = np.full((text_top + len(lines) * line_px + margin // 2, width), 255, np.uint8)
    out[margin : margin + n * cell, margin : margin + n * cell] = square
    if line_px:
        font = cv2.FONT_HERSHEY_SIMPLEX
        (tw, th), _ = cv2.getTextSize(max(lines, key=len), font, 1.0, 2)
        scale = min(0.6 * line_px / th, 0.9 * width / tw)
        thickness = max(int(round(scale * 2)), 1)
        for i, text in enumerate(lines):
            (w, h), _ = cv2.getTextSize(text, font, scale, thickness)
            top = text_top + i * line_px + (line_px + h) // 2
            cv2.putText(out, text, ((width - w) // 2, top), font, scale, 0, thickness, cv2.LINE_AA)
    return out


def ugv_disc_sheet(side_px: int = 800) -> Image:
    """A printable image of the single-UGV top marking the localizer looks for: a disc,
    yellow on its front half and blue on its back half (``camera_sim.camera``'s
    ``FRONT_BGR`` and ``BACK_BGR``), the front to the right, on white, with a caption."""
    from camera_sim.camera import BACK_BGR, FRONT_BGR

    line_px = max(side_px // 12, 1)
    out = np.full((side_px + 2 * line_px, side_px, 3), 255, np.uint8)
    centre, radius = (side_px // 2, side_px // 2), side_px // 2 - 2
    blue = tuple(int(c) for c in BACK_BGR)
    yellow = tuple(int(c) for c in FRONT_BGR)
    cv2.ellipse(out, centre, (radius, radius), 0, 90, 270, blue, -1, cv2.LINE_AA)
    cv2.ellipse(out, centre, (radius, radius), 0, -90, 90, yellow, -1, cv2.LINE_AA)
    font = cv2.FONT_HERSHEY_SIMPLEX
    text = "UGV top: 0.20 m across, yellow half to the front ->"
    (tw, th), _ = cv2.getTextSize(text, font, 1.0, 2)
    scale = min(0.6 * line_px / th, 0.95 * side_px / tw)
    thickness = max(int(round(scale * 2)), 1)
    (w, h), _ = cv2.getTextSize(text, font, scale, thickness)
    org = ((side_px - w) // 2, side_px + line_px + h // 2)
    cv2.putText(out, text, org, font, scale, (0, 0, 0), thickness, cv2.LINE_AA)
    return out


# -- helpers --------------------------------------------------------------------------
def _world_to_rectified(world: Matrix, geometry: GridGeometry) -> Matrix:
    """(col, row) of world (x, y) points in the rectified image, pixel centres at integers."""
    s = geometry.resolution_m
    return np.column_stack((world[:, 0] / s - 0.5, geometry.height - world[:, 1] / s - 0.5))


def _rectified_corners(geometry: GridGeometry) -> Matrix:
    """The rectified image's outer corners (its pixels' outer edges), (col, row)."""
    w, h = geometry.width - 0.5, geometry.height - 0.5
    return np.array([[-0.5, -0.5], [w, -0.5], [w, h], [-0.5, h]], np.float64)


def _apply(H: Matrix, points: Matrix) -> Matrix:
    """Points (N x 2) through a homography."""
    ones = np.ones((points.shape[0], 1))
    mapped = np.hstack((points, ones)) @ H.T
    out: Matrix = mapped[:, :2] / mapped[:, 2:3]
    return out


def _rms(a: Matrix, b: Matrix) -> float:
    return float(math.sqrt(np.mean(np.sum((a - b) ** 2, axis=1))))


def _check_spread(points: Matrix, name: str, unit: str) -> None:
    """Refuse points among which no 4 are in general position (no 3 on a line): a
    homography is not determined by them."""
    extent = float(np.max(np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)))
    if extent <= 0.0:
        raise InvalidParameter(f"the calibration's {name} points are all the same point")
    tol = COLLINEAR_FRACTION * extent
    n = len(points)

    def on_a_line(i: int, j: int, k: int) -> bool:
        a, b, c = points[i], points[j], points[k]
        ab, ac = b - a, c - a
        base = max(
            float(np.linalg.norm(ab)), float(np.linalg.norm(ac)), float(np.linalg.norm(c - b))
        )
        if base <= tol:
            return True
        area2 = abs(float(ab[0] * ac[1] - ab[1] * ac[0]))
        return area2 / base <= tol  # the triangle's least height, near enough

    if _greedy_general_position(points, tol):
        return
    # The greedy pick can miss a contrived set; look at every 4 of a small one.
    if n <= 12:
        for quad in itertools.combinations(range(n), 4):
            if not any(on_a_line(*tri) for tri in itertools.combinations(quad, 3)):
                return
    raise InvalidParameter(
        f"the calibration's {name} points are degenerate: no 4 of them are clear of a line "
        f"through 3 others (within {tol:.3g} {unit}); spread them out, one near each "
        "corner of the workspace"
    )


def _distance_to_line(points: Matrix, a: Matrix, b: Matrix) -> Matrix:
    d = b - a
    norm = float(np.linalg.norm(d))
    rel = points - a
    out: Matrix = np.abs(rel[:, 0] * d[1] - rel[:, 1] * d[0]) / norm
    return out


def _greedy_general_position(points: Matrix, tol: float) -> bool:
    """Whether 4 points clear of each other's lines are found greedily: the two farthest
    apart, the one farthest from their line, then the one farthest from the three lines."""
    gaps = np.linalg.norm(points[:, None, :] - points[None, :, :], axis=2)
    i, j = np.unravel_index(int(np.argmax(gaps)), gaps.shape)
    a, b = points[i], points[j]
    k = int(np.argmax(_distance_to_line(points, a, b)))
    c = points[k]
    if _distance_to_line(c[None, :], a, b)[0] <= tol:
        return False
    clear = np.minimum.reduce(
        [
            _distance_to_line(points, a, b),
            _distance_to_line(points, a, c),
            _distance_to_line(points, b, c),
        ]
    )
    return bool(np.max(clear) > tol)


def _local_scales(Hinv: Matrix, geometry: GridGeometry) -> tuple[float, float]:
    """The least and the greatest local scale of the camera's view of the workspace
    (camera px per rectified px: the singular values of the map's Jacobian), on a grid
    over the workspace."""
    least, most = math.inf, 0.0
    for c in np.linspace(-0.5, geometry.width - 0.5, 9):
        for r in np.linspace(-0.5, geometry.height - 0.5, 9):
            p = Hinv @ np.array([c, r, 1.0])
            w = p[2]
            u, v = p[0] / w, p[1] / w
            J = np.array(
                [
                    [(Hinv[0, 0] - u * Hinv[2, 0]) / w, (Hinv[0, 1] - u * Hinv[2, 1]) / w],
                    [(Hinv[1, 0] - v * Hinv[2, 0]) / w, (Hinv[1, 1] - v * Hinv[2, 1]) / w],
                ]
            )
            sv = np.linalg.svd(J, compute_uv=False)
            least, most = min(least, float(sv[-1])), max(most, float(sv[0]))
    return least, most


def _pyramid_levels(least_scale: float) -> int:
    """How many times the camera image can be halved and still hold the rectified
    resolution everywhere on the workspace."""
    if not least_scale >= 2.0:
        return 0
    return min(int(math.floor(math.log2(least_scale))), 6)
