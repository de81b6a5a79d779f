"""From the edge map E to the configuration space the planner solves on.

The steps, in order: mask out the UGV's own footprint, fill closed contours so that an
obstacle's inside is blocked, treat the image border as a wall, and grow every obstacle
by the robot radius plus a margin.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from server.vision.edges import EdgeParams, detect_edges
from server.vision.localize import UGVNotFound, localize
from shared.errors import InvalidParameter
from shared.geometry import GridGeometry

BoolImage = npt.NDArray[np.bool_]


class ObstacleParams(BaseModel):
    """How edges become configuration-space obstacles.

    ``max_hole_fraction``: a region closed off by edges (or by edges and the image
    border) is taken to be an obstacle's inside, and filled, when it covers at most this
    fraction of the image; larger closed regions are floor, such as the two halves of a
    room split by a barrier.
    """

    model_config = ConfigDict(frozen=True, extra="forbid")

    robot_radius_m: float = Field(0.10, ge=0.0)
    margin_m: float = Field(0.03, ge=0.0)
    max_hole_fraction: float = Field(0.10, ge=0.0, le=1.0)
    border_is_wall: bool = True


# A pixel may be at most this fraction of the UGV's radius. At half (5 cm for the
# reference UGV) the disc marking is found to 0.6 cm, and the obstacles' margin (0.13 m)
# is still 2.6 cells; at 0.1 m a pixel the margin is 1.3 cells and walls close the way,
# at 0.125 m the UGV is not found at all.
MIN_RADIUS_PX = 2.0


def goal_clearance_m(params: ObstacleParams | None = None) -> float:
    """How far the UGV's centre stays from the map's edge, which is a wall (with
    ``border_is_wall``): its radius and the margin, as from any obstacle."""
    params = params or ObstacleParams()
    return params.robot_radius_m + params.margin_m if params.border_is_wall else 0.0


def coarsest_pixel_m(params: ObstacleParams | None = None) -> float:
    """The largest pixel (m) of an image the server can find the UGV in and plan on."""
    return (params or ObstacleParams()).robot_radius_m / MIN_RADIUS_PX


def smallest_image(
    size_m: tuple[float, float], params: ObstacleParams | None = None
) -> tuple[int, int]:
    """(width, height) in px of the smallest image of a workspace of ``size_m`` (m)."""
    pixel = coarsest_pixel_m(params)
    # The tolerance keeps 4.0 / 0.05 at 80, not 81, whatever the rounding.
    return math.ceil(size_m[0] / pixel - 1e-9), math.ceil(size_m[1] / pixel - 1e-9)


def check_image_size(
    width: int, height: int, size_m: tuple[float, float], params: ObstacleParams | None = None
) -> None:
    """InvalidParameter for an image of ``width`` x ``height`` px too coarse for a
    workspace of ``size_m``: in it the UGV could not be found, nor kept clear of
    obstacles (a 1 x 1 px image has a 4 m pixel on the reference workspace)."""
    min_w, min_h = smallest_image(size_m, params)
    if width >= min_w and height >= min_h:
        return
    pixel = max(size_m[0] / width, size_m[1] / height)
    raise InvalidParameter(
        f"the image is {width}x{height} px: on the {size_m[0]:g} x {size_m[1]:g} m workspace "
        f"a pixel is {pixel:.3g} m, coarser than the {coarsest_pixel_m(params):g} m (half "
        f"the UGV's radius) the server needs to find the UGV and keep it clear of "
        f"obstacles; send at least {min_w} x {min_h} px"
    )


@dataclass(frozen=True, slots=True)
class Disc:
    """A disc in pixel coordinates (the UGV's footprint in an image)."""

    row: float
    col: float
    radius_px: float


@dataclass(frozen=True, slots=True)
class ObstacleMap:
    """The result of :func:`build_obstacle_map`.

    ``obstacles`` holds the physical obstacles (edges and filled insides); ``free`` is the
    configuration space: cells where the robot's centre may be.
    """

    edges: BoolImage
    obstacles: BoolImage
    free: BoolImage
    geometry: GridGeometry
    grow_px: float

    @property
    def obstacle_fraction(self) -> float:
        return float(self.obstacles.mean())


def disc_mask(shape: tuple[int, int], disc: Disc) -> BoolImage:
    """True inside ``disc``."""
    rows, cols = np.ogrid[: shape[0], : shape[1]]
    return (rows - disc.row) ** 2 + (cols - disc.col) ** 2 <= disc.radius_px**2


def fill_closed_regions(edges: BoolImage, max_fraction: float) -> BoolImage:
    """Edges plus every closed non-edge region no larger than ``max_fraction`` of the image.

    Regions are 4-connected, the connectivity the 5-point Laplacian sees, and the image
    border bounds them.
    """
    count, labels = cv2.connectedComponents((~edges).astype(np.uint8), connectivity=4)
    areas = np.bincount(labels.ravel(), minlength=count)
    small = areas <= max_fraction * edges.size
    small[0] = True  # label 0 is the edge pixels themselves
    filled: BoolImage = small[labels]
    return filled


def grow(obstacles: BoolImage, radius_px: float, border_is_wall: bool) -> BoolImage:
    """Free configuration space: cells farther than ``radius_px`` from every obstacle.

    Exact Euclidean distances between cell centres; with ``border_is_wall`` the ring
    just outside the image counts as an obstacle too.
    """
    pad = 1 if border_is_wall else 0
    src = np.pad(~obstacles, pad, constant_values=False) if pad else ~obstacles
    if not src.any():
        return np.zeros(obstacles.shape, dtype=bool)
    if src.all():
        return np.ones(obstacles.shape, dtype=bool)
    dist = cv2.distanceTransform(src.astype(np.uint8), cv2.DIST_L2, cv2.DIST_MASK_PRECISE)
    if pad:
        dist = dist[1:-1, 1:-1]
    return dist > radius_px


def build_obstacle_map(
    edges: BoolImage,
    geometry: GridGeometry,
    params: ObstacleParams | None = None,
    ugv: Disc | None = None,
) -> ObstacleMap:
    """The configuration-space map for an edge map of a workspace image.

    ``ugv`` is where the UGV itself stands in the image: its edges are ignored, so the
    robot is never an obstacle to itself.
    """
    params = params or ObstacleParams()
    if edges.shape != (geometry.height, geometry.width):
        raise ValueError(f"edge map {edges.shape} does not match the geometry")
    if ugv is not None:
        edges = edges & ~disc_mask(edges.shape, ugv)
    obstacles = fill_closed_regions(edges, params.max_hole_fraction)
    grow_px = (params.robot_radius_m + params.margin_m) / geometry.resolution_m
    free = grow(obstacles, grow_px, params.border_is_wall)
    return ObstacleMap(edges, obstacles, free, geometry, grow_px)


def obstacle_map_from_frame(
    image: npt.NDArray[np.uint8],
    geometry: GridGeometry,
    params: ObstacleParams | None = None,
    edge_params: EdgeParams | None = None,
) -> ObstacleMap:
    """The obstacle map seen in a camera frame, with the UGV's own footprint masked out.

    If the UGV is not in view, nothing is masked.
    """
    params = params or ObstacleParams()
    try:
        pose = localize(image, geometry)
        radius_px = params.robot_radius_m / geometry.resolution_m + 3.0
        ugv = Disc(pose.row, pose.col, radius_px)
    except UGVNotFound:
        ugv = None
    return build_obstacle_map(detect_edges(image, edge_params), geometry, params, ugv)
