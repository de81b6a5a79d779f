"""Workspace scenes with known obstacle geometry.

A scene is the truth of a workspace: its size, its obstacles as shapes in world meters
(or, for a user's image, a truth mask), and a start pose and goal that suit it. The
camera (``camera_sim.camera``) renders it; scoring uses the same truth, never the edge
map, for clearance and collisions.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from camera_sim.scene_files import ALL_SCENES as ALL_SCENES
from camera_sim.scene_files import DEFAULT_SCENE as DEFAULT_SCENE
from camera_sim.scene_files import FLEET_DIR as FLEET_DIR
from camera_sim.scene_files import FLEET_SCENES as FLEET_SCENES
from camera_sim.scene_files import SCENARIO_DIR as SCENARIO_DIR
from camera_sim.scene_files import SCENES as SCENES
from camera_sim.scene_files import STILL_SCENES as STILL_SCENES
from camera_sim.scene_files import builtin_path
from shared import scenario
from shared.errors import InvalidParameter
from shared.geometry import GridGeometry
from shared.scenario import Scenario, load_scenario

REFERENCE_GEOMETRY = GridGeometry(240, 320, 4.0 / 320)
BoolImage = npt.NDArray[np.bool_]
Pose = tuple[float, float, float]  # x, y (m), theta (rad)


@dataclass(frozen=True)
class Box:
    """An axis-aligned rectangle: centre (x, y) and size (w, h), meters."""

    x: float
    y: float
    w: float
    h: float

    def corners(self) -> list[tuple[float, float]]:
        hw, hh = self.w / 2, self.h / 2
        return [
            (self.x - hw, self.y - hh),
            (self.x + hw, self.y - hh),
            (self.x + hw, self.y + hh),
            (self.x - hw, self.y + hh),
        ]


@dataclass(frozen=True)
class Round:
    """A disc-shaped obstacle: centre (x, y) and radius r, meters."""

    x: float
    y: float
    r: float


@dataclass(frozen=True)
class Polygon:
    """A polygon given by its vertices in meters (any order around the outline)."""

    points: tuple[tuple[float, float], ...]


Shape = Box | Round | Polygon
Mover = scenario.DiscMover | scenario.BoxMover


def mover_shape(mover: Mover, t_s: float) -> Box | Round:
    """Where a mover is, and what it covers, ``t_s`` seconds after the run started."""
    x, y = mover.center_at(t_s)
    if isinstance(mover, scenario.DiscMover):
        return Round(x, y, mover.disc)
    return Box(x, y, mover.box[0], mover.box[1])


def distance_to(shape: Box | Round, x: float, y: float) -> tuple[float, float, float]:
    """Signed distance from (x, y) to a shape's outline (negative inside), and the unit
    vector from the point toward the shape's nearest point (away from it when inside)."""
    if isinstance(shape, Round):
        dx, dy = shape.x - x, shape.y - y
        d = math.hypot(dx, dy)
        if d < 1e-12:
            return -shape.r, 1.0, 0.0
        return d - shape.r, dx / d, dy / d
    hw, hh = shape.w / 2, shape.h / 2
    qx, qy = x - shape.x, y - shape.y
    ox, oy = abs(qx) - hw, abs(qy) - hh
    if ox <= 0 and oy <= 0:  # inside: the nearest side is the way out
        if ox > oy:
            return ox, -math.copysign(1.0, qx), 0.0
        return oy, 0.0, -math.copysign(1.0, qy)
    ex, ey = max(ox, 0.0) * math.copysign(1.0, qx), max(oy, 0.0) * math.copysign(1.0, qy)
    d = math.hypot(ex, ey)
    return d, -ex / d, -ey / d


@dataclass(frozen=True, eq=False)
class Scene:
    """A workspace: geometry, obstacles, start pose and goal (meters, radians).

    ``shapes`` are drawn over a synthetic floor; a user's workspace instead brings its
    own ``background`` image (BGR, the camera's size) and a ``mask`` of true obstacles.
    """

    name: str
    geometry: GridGeometry
    shapes: tuple[Shape, ...]
    start: Pose
    goal_xy: tuple[float, float]
    background: npt.NDArray[np.uint8] | None = field(default=None, repr=False)
    mask: BoolImage | None = field(default=None, repr=False)
    movers: tuple[Mover, ...] = ()  # shapes that move on their own (people, doors)

    @property
    def start_xy(self) -> tuple[float, float]:
        return self.start[0], self.start[1]

    def movers_at(self, t_s: float) -> tuple[Box | Round, ...]:
        """The movers as shapes, where they are ``t_s`` seconds after the run started."""
        return tuple(mover_shape(m, t_s) for m in self.movers)

    def truth_mask(self, scale: int = 1, t_s: float | None = None) -> BoolImage:
        """True on the pixels (at ``scale`` x the camera resolution) obstacles cover;
        with ``t_s``, the movers where they are then too."""
        h, w = self.geometry.height * scale, self.geometry.width * scale
        if self.mask is not None:
            out = (
                cv2.resize(self.mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
            )
            if t_s is None or not self.movers:
                return out
            canvas = out.astype(np.uint8)
            draw_shapes(canvas, self.movers_at(t_s), self.geometry, scale, 1)
            return canvas > 0
        canvas = np.zeros((h, w), np.uint8)
        shapes = self.shapes if t_s is None else self.shapes + self.movers_at(t_s)
        draw_shapes(canvas, shapes, self.geometry, scale, 1)
        return canvas > 0


def _px(geometry: GridGeometry, scale: int, x: float, y: float) -> tuple[float, float]:
    """Continuous (col, row) image coordinates of a world point, pixel edges at integers."""
    s = geometry.resolution_m / scale
    return x / s, geometry.height * scale - y / s


def draw_shapes(
    canvas: npt.NDArray[np.uint8],
    shapes: tuple[Shape, ...] | tuple[Box | Round, ...],
    geometry: GridGeometry,
    scale: int,
    value: int | tuple[int, ...],
) -> None:
    """Fill the shapes into ``canvas`` (drawn at ``scale`` x the camera resolution).

    Each shape is cut to the canvas first: OpenCV's fill walks a polygon's whole outline,
    so a box 1e4 m across took 33 ms and a disc 170 ms, however little of it showed.
    Shapes within the canvas are drawn exactly as they always were."""
    shift = 4  # sub-pixel vertex precision for cv2 drawing
    k = 1 << shift
    colour = value if isinstance(value, tuple) else (value,)
    height, width = canvas.shape[:2]
    for shape in shapes:
        if isinstance(shape, Round):
            cx, cy = _px(geometry, scale, shape.x, shape.y)
            radius = shape.r / geometry.resolution_m * scale
            if radius > _HUGE * max(width, height):
                _fill_disc(canvas, cx, cy, radius, colour)
                continue
            cv2.circle(
                canvas,
                (round((cx - 0.5) * k), round((cy - 0.5) * k)),
                round(radius * k),
                colour,
                -1,
                cv2.LINE_8,
                shift,
            )
            continue
        points = shape.corners() if isinstance(shape, Box) else list(shape.points)
        outline = _clip_to(
            [_px(geometry, scale, x, y) for x, y in points], width + _MARGIN, height + _MARGIN
        )
        if len(outline) < 3:
            continue  # nothing of it on the canvas
        pts = np.array(
            [[round((p[0] - 0.5) * k), round((p[1] - 0.5) * k)] for p in outline], np.int32
        )
        cv2.fillPoly(canvas, [pts], colour, cv2.LINE_8, shift)


# How far (px) beyond the canvas a cut outline runs: no edge of it is then drawn.
_MARGIN = 2.0
# A disc of a radius this many times the canvas's side is filled pixel by pixel instead.
_HUGE = 2.0


def _clip_to(
    outline: list[tuple[float, float]], right: float, bottom: float
) -> list[tuple[float, float]]:
    """The part of a polygon (image coordinates) within [-margin, right] x [-margin,
    bottom] (Sutherland-Hodgman: exact for filling, the window being convex); the
    outline itself when it is all inside, so that its drawing does not change."""
    low = -_MARGIN
    if all(low <= x <= right and low <= y <= bottom for x, y in outline):
        return outline
    edges = (
        (0, low, False),  # x >= low
        (0, right, True),  # x <= right
        (1, low, False),  # y >= low
        (1, bottom, True),  # y <= bottom
    )
    out = outline
    for axis, bound, upper in edges:
        if not out:
            break
        points, out = out, []

        def inside(
            p: tuple[float, float], axis: int = axis, bound: float = bound, upper: bool = upper
        ) -> bool:
            return p[axis] <= bound if upper else p[axis] >= bound

        for a, b in zip(points, points[1:] + points[:1], strict=True):
            if inside(b):
                if not inside(a):
                    out.append(_cross(a, b, axis, bound))
                out.append(b)
            elif inside(a):
                out.append(_cross(a, b, axis, bound))
    return out


def _cross(
    a: tuple[float, float], b: tuple[float, float], axis: int, bound: float
) -> tuple[float, float]:
    """Where the segment a-b crosses the line ``axis`` = ``bound``."""
    t = (bound - a[axis]) / (b[axis] - a[axis])
    x, y = a[0] + t * (b[0] - a[0]), a[1] + t * (b[1] - a[1])
    return (bound, y) if axis == 0 else (x, bound)


def _fill_disc(
    canvas: npt.NDArray[np.uint8], cx: float, cy: float, radius: float, colour: tuple[int, ...]
) -> None:
    """Fill a disc far larger than the canvas (image coordinates, pixel edges at
    integers) as the polygon of its chords through the canvas's pixel rows, cut to the
    canvas: a cost of the canvas's height, not of the disc's outline."""
    height, width = canvas.shape[:2]
    rows = np.arange(height, dtype=np.float64) + 0.5  # the rows' centres
    dy = rows - cy
    hit = np.abs(dy) <= radius
    if not hit.any():
        return
    rows, dy = rows[hit], dy[hit]
    half = np.sqrt(radius**2 - dy**2)
    low, high = -_MARGIN, width + _MARGIN
    left = np.clip(cx - half, low, high)
    right = np.clip(cx + half, low, high)
    keep = right > left
    if not keep.any():
        return
    rows, left, right = rows[keep], left[keep], right[keep]
    k = 1 << 4
    outline = np.concatenate((np.column_stack((left, rows)), np.column_stack((right, rows))[::-1]))
    pts = np.rint((outline - 0.5) * k).astype(np.int32)
    cv2.fillPoly(canvas, [pts], colour, cv2.LINE_8, 4)


def clearance_map(scene: Scene, scale: int = 4) -> tuple[npt.NDArray[np.float32], float]:
    """Distance (m) from each fine pixel centre to the nearest true static obstacle or
    wall (movers are measured one by one, as they move: :func:`distance_to`).

    Returns the map at ``scale`` x the camera resolution and the size of its pixels.
    """
    blocked = scene.truth_mask(scale)
    padded = np.pad(~blocked, 1, constant_values=False)  # the workspace walls
    dist = cv2.distanceTransform(padded.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    pixel_m = scene.geometry.resolution_m / scale
    return dist[1:-1, 1:-1] * pixel_m, pixel_m


# ------------------------------------------------------------------ built-in scenes

# The names and files of the built-in scenes are camera_sim.scene_files' (no cv2 there).


def builtin_scenario(name: str) -> Scenario:
    """The built-in scenario called ``name``; InvalidParameter naming the choices."""
    path = builtin_path(name)
    if path is None:
        raise InvalidParameter(f"unknown scene {name!r}; built-in scenes: {', '.join(ALL_SCENES)}")
    return load_scenario(path)


def scene_by_name(name: str) -> Scene:
    return scene_from_scenario(builtin_scenario(name))


def several_boxes() -> Scene:
    return scene_by_name("several-boxes")


def _shape_of(obstacle: scenario.Box | scenario.Disc | scenario.Polygon) -> Shape:
    if isinstance(obstacle, scenario.Box):
        return Box(*obstacle.box)
    if isinstance(obstacle, scenario.Disc):
        return Round(*obstacle.disc)
    return Polygon(tuple(obstacle.polygon))


def scene_from_scenario(spec: Scenario, ugv: int = 0) -> Scene:
    """The scene a scenario describes, seen by the camera at ``spec.pixels``, with the
    start and goal of its ``ugv``-th UGV."""
    width, height = spec.pixels
    geometry = GridGeometry.from_workspace_size(height, width, spec.size_m)
    entry = spec.ugvs[ugv]
    x, y, theta_deg = entry.start
    return Scene(
        spec.name,
        geometry,
        tuple(_shape_of(o) for o in spec.obstacles),
        (x, y, math.radians(theta_deg)),
        (entry.goal[0], entry.goal[1]),
        movers=tuple(spec.movers),
    )


def random_boxes(seed: int, count: int = 12, geometry: GridGeometry = REFERENCE_GEOMETRY) -> Scene:
    """``count`` boxes of random size and place (seeded), clear of the corners."""
    rng = np.random.default_rng(seed)
    w_m, h_m = geometry.size_m
    boxes = tuple(
        Box(
            float(rng.uniform(0.6, w_m - 0.6)),
            float(rng.uniform(0.5, h_m - 0.5)),
            float(rng.uniform(0.15, 0.5)),
            float(rng.uniform(0.15, 0.5)),
        )
        for _ in range(count)
    )
    return Scene(f"random-boxes-{seed}", geometry, boxes, (0.3, 0.3, 0.0), (w_m - 0.3, h_m - 0.3))


def user_workspace(
    name: str,
    image: npt.NDArray[np.uint8],
    mask: BoolImage | None,
    size_m: tuple[float, float],
    start: Pose,
    goal_xy: tuple[float, float],
) -> Scene:
    """A scene from a user's workspace image, with an optional true obstacle mask."""
    h, w = image.shape[:2]
    geometry = GridGeometry.from_workspace_size(h, w, size_m)
    if mask is not None and mask.shape[:2] != (h, w):
        raise InvalidParameter(
            f"the truth mask is {mask.shape[1]}x{mask.shape[0]}, the image {w}x{h}"
        )
    bgr = np.ascontiguousarray(
        image if image.ndim == 3 else cv2.cvtColor(image, cv2.COLOR_GRAY2BGR), dtype=np.uint8
    )
    return Scene(name, geometry, (), start, goal_xy, background=bgr, mask=mask)
