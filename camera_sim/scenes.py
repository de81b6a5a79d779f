"""Workspace scenes with known obstacle geometry.

A scene is the truth of a workspace: its size, its obstacles as shapes in world meters
(or, for a user's image, a truth mask), and a start pose and goal that suit it. The
camera (``camera_sim.camera``) renders it; scoring uses the same truth, never the edge
map, for clearance and collisions.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import cv2
import numpy as np
import numpy.typing as npt

from shared.errors import InvalidParameter
from shared.geometry import GridGeometry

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

    @property
    def start_xy(self) -> tuple[float, float]:
        return self.start[0], self.start[1]

    def truth_mask(self, scale: int = 1) -> BoolImage:
        """True on the pixels (at ``scale`` x the camera resolution) obstacles cover."""
        h, w = self.geometry.height * scale, self.geometry.width * scale
        if self.mask is not None:
            return (
                cv2.resize(self.mask.astype(np.uint8), (w, h), interpolation=cv2.INTER_NEAREST) > 0
            )
        canvas = np.zeros((h, w), np.uint8)
        draw_shapes(canvas, self.shapes, self.geometry, scale, 1)
        return canvas > 0


def _px(geometry: GridGeometry, scale: int, x: float, y: float) -> tuple[float, float]:
    """Continuous (col, row) image coordinates of a world point, pixel edges at integers."""
    s = geometry.resolution_m / scale
    return x / s, geometry.height * scale - y / s


def draw_shapes(
    canvas: npt.NDArray[np.uint8],
    shapes: tuple[Shape, ...],
    geometry: GridGeometry,
    scale: int,
    value: int | tuple[int, ...],
) -> None:
    """Fill the shapes into ``canvas`` (drawn at ``scale`` x the camera resolution)."""
    shift = 4  # sub-pixel vertex precision for cv2 drawing
    k = 1 << shift
    colour = value if isinstance(value, tuple) else (value,)
    for shape in shapes:
        if isinstance(shape, Round):
            cx, cy = _px(geometry, scale, shape.x, shape.y)
            radius = shape.r / geometry.resolution_m * scale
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
        pts = np.array(
            [
                [round((p[0] - 0.5) * k), round((p[1] - 0.5) * k)]
                for p in (_px(geometry, scale, x, y) for x, y in points)
            ],
            np.int32,
        )
        cv2.fillPoly(canvas, [pts], colour, cv2.LINE_8, shift)


def clearance_map(scene: Scene, scale: int = 4) -> tuple[npt.NDArray[np.float32], float]:
    """Distance (m) from each fine pixel centre to the nearest true obstacle or wall.

    Returns the map at ``scale`` x the camera resolution and the size of its pixels.
    """
    blocked = scene.truth_mask(scale)
    padded = np.pad(~blocked, 1, constant_values=False)  # the workspace walls
    dist = cv2.distanceTransform(padded.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    pixel_m = scene.geometry.resolution_m / scale
    return dist[1:-1, 1:-1] * pixel_m, pixel_m


# ------------------------------------------------------------------ built-in scenes


def several_boxes() -> Scene:
    """A dozen boxes of assorted sizes in the reference 4 m x 3 m workspace."""
    boxes = (
        Box(0.70, 2.30, 0.30, 0.30),
        Box(1.30, 1.20, 0.40, 0.25),
        Box(0.60, 0.70, 0.25, 0.45),
        Box(1.90, 2.40, 0.50, 0.20),
        Box(2.00, 1.60, 0.25, 0.25),
        Box(1.70, 0.45, 0.35, 0.30),
        Box(2.60, 0.90, 0.20, 0.60),
        Box(2.80, 2.10, 0.35, 0.35),
        Box(3.40, 1.40, 0.30, 0.20),
        Box(3.30, 0.45, 0.25, 0.25),
        Box(3.50, 2.55, 0.30, 0.25),
        Box(1.20, 1.95, 0.20, 0.20),
    )
    return Scene("several-boxes", REFERENCE_GEOMETRY, boxes, (0.30, 0.30, 0.0), (3.70, 2.00))


def mixed_shapes() -> Scene:
    """Obstacles of different shapes and sizes: discs, a triangle, an L, boxes (Fig. 10)."""
    shapes: tuple[Shape, ...] = (
        Round(1.00, 1.90, 0.25),
        Round(2.60, 0.80, 0.15),
        Polygon(((1.60, 0.40), (2.20, 0.40), (1.90, 1.00))),
        Polygon(
            ((2.70, 1.60), (3.30, 1.60), (3.30, 1.80), (2.90, 1.80), (2.90, 2.50), (2.70, 2.50))
        ),
        Box(1.80, 2.45, 0.60, 0.20),
        Box(0.90, 0.80, 0.20, 0.50),
    )
    return Scene("mixed-shapes", REFERENCE_GEOMETRY, shapes, (0.30, 1.40, 0.0), (3.70, 1.00))


def few_large() -> Scene:
    """Two large obstacles that force a long detour."""
    shapes = (Box(1.30, 1.80, 0.50, 1.90), Box(2.70, 1.20, 0.50, 1.90))
    return Scene("few-large", REFERENCE_GEOMETRY, shapes, (0.35, 0.40, math.pi / 2), (3.65, 2.60))


def cluttered_room() -> Scene:
    """Many small obstacles: furniture legs, bins and boxes."""
    rng = np.random.default_rng(17)
    shapes: list[Shape] = []
    while len(shapes) < 26:
        x, y = float(rng.uniform(0.6, 3.4)), float(rng.uniform(0.4, 2.6))
        if math.hypot(x - 0.3, y - 0.3) < 0.6 or math.hypot(x - 3.7, y - 2.7) < 0.6:
            continue
        if rng.random() < 0.5:
            shapes.append(Round(x, y, float(rng.uniform(0.05, 0.10))))
        else:
            shapes.append(Box(x, y, float(rng.uniform(0.10, 0.20)), float(rng.uniform(0.10, 0.20))))
    return Scene(
        "cluttered-room", REFERENCE_GEOMETRY, tuple(shapes), (0.30, 0.30, 0.0), (3.70, 2.70)
    )


def corridor() -> Scene:
    """A winding corridor about 0.5 m wide between long walls."""
    shapes = (
        Box(1.00, 1.95, 0.10, 2.10),
        Box(2.00, 1.05, 0.10, 2.10),
        Box(3.00, 1.95, 0.10, 2.10),
    )
    return Scene("corridor", REFERENCE_GEOMETRY, shapes, (0.40, 2.60, -math.pi / 2), (3.60, 2.60))


def barrier() -> Scene:
    """A wall splitting the room in two: the goal cannot be reached (paper III.C)."""
    shapes = (Box(2.00, 1.50, 0.12, 3.00),)
    return Scene("barrier", REFERENCE_GEOMETRY, shapes, (0.80, 1.50, 0.0), (3.20, 1.50))


SCENES: dict[str, Callable[[], Scene]] = {
    "several-boxes": several_boxes,
    "mixed-shapes": mixed_shapes,
    "few-large": few_large,
    "cluttered-room": cluttered_room,
    "corridor": corridor,
    "barrier": barrier,
}
DEFAULT_SCENE = "several-boxes"


def scene_by_name(name: str) -> Scene:
    try:
        return SCENES[name]()
    except KeyError:
        raise InvalidParameter(
            f"unknown scene {name!r}; built-in scenes: {', '.join(SCENES)}"
        ) from None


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
