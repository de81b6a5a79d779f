"""Pixel and world frames, in one place (DESIGN.md section 3).

World frame (REP-103): origin at the workspace's bottom-left corner, x right, y up,
theta counter-clockwise from +x. Pixel frame: (row, col) from the top-left, as numpy
indexes it, with integer coordinates at cell centres. For pixel size ``s`` and image
height ``H``::

    x = (col + 0.5) * s        y = (H - row - 0.5) * s
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
import numpy.typing as npt

from shared.errors import InvalidParameter


@dataclass(frozen=True, slots=True)
class GridGeometry:
    """Size of a grid and the side of one of its square cells, in meters."""

    height: int
    width: int
    resolution_m: float

    def __post_init__(self) -> None:
        if self.height <= 0 or self.width <= 0:
            raise InvalidParameter(f"grid must be non-empty, got {self.height}x{self.width}")
        if not self.resolution_m > 0:
            raise InvalidParameter(f"resolution must be positive, got {self.resolution_m}")

    @classmethod
    def from_workspace_size(
        cls, height: int, width: int, size_m: tuple[float, float]
    ) -> GridGeometry:
        """Geometry of an image of ``height x width`` px showing ``size_m = (x_m, y_m)``.

        Pixels must be square: the two sizes must agree to 1 %.
        """
        x_m, y_m = size_m
        if not (x_m > 0 and y_m > 0):
            raise InvalidParameter(f"workspace size must be positive, got {x_m}x{y_m} m")
        sx, sy = x_m / width, y_m / height
        if abs(sx - sy) > 0.01 * max(sx, sy):
            raise InvalidParameter(
                f"workspace {x_m}x{y_m} m does not match a {width}x{height} px image with "
                f"square pixels ({sx:.4f} m/px across, {sy:.4f} m/px down)"
            )
        return cls(height, width, (sx + sy) / 2)

    @property
    def size_m(self) -> tuple[float, float]:
        """Workspace extent (x, y) in meters."""
        return self.width * self.resolution_m, self.height * self.resolution_m

    def pixel_to_world(self, row: float, col: float) -> tuple[float, float]:
        """World (x, y) in meters of a (sub-)pixel position."""
        s = self.resolution_m
        return (col + 0.5) * s, (self.height - row - 0.5) * s

    def world_to_pixel(self, x: float, y: float) -> tuple[float, float]:
        """Sub-pixel (row, col) of a world position in meters."""
        s = self.resolution_m
        return self.height - y / s - 0.5, x / s - 0.5

    def pixels_to_world(self, rc: npt.NDArray[np.float64]) -> npt.NDArray[np.float64]:
        """World (x, y) of an (N, 2) array of (row, col) positions."""
        rc = np.asarray(rc, dtype=np.float64).reshape(-1, 2)
        s = self.resolution_m
        return np.column_stack(((rc[:, 1] + 0.5) * s, (self.height - rc[:, 0] - 0.5) * s))

    def contains_pixel(self, row: float, col: float) -> bool:
        """Whether a sub-pixel position lies inside the grid (cell squares included)."""
        return -0.5 <= row < self.height - 0.5 and -0.5 <= col < self.width - 0.5

    def cell_of(self, row: float, col: float) -> tuple[int, int]:
        """The integer cell whose square holds a sub-pixel position."""
        return round(row), round(col)


# The server plans on the camera's pixel grid, and the field's factorization grows
# faster than the pixel count (320 x 240: 0.14 s, 184 MB; 1280 x 960: 3.5 s, 0.84 GB):
# this is its default cap (ISPACE_SERVER_MAX_WORKSPACE_PIXELS), and what a scenario or
# a calibration may ask the camera for.
MAX_WORKSPACE_PIXELS = 1280 * 1024
# A fleet's ArUco markers are found at 0.625 cm a pixel, mostly not at 1.25 cm.
MARKER_RESOLUTION_M = 0.008


def too_coarse_for_markers(geometry: GridGeometry) -> str | None:
    """Why a camera of ``geometry`` cannot see a UGV's ArUco marker, or None when it
    can: the one rule of the server (a marker not found) and of a scenario (at load)."""
    if geometry.resolution_m <= MARKER_RESOLUTION_M:
        return None
    return (
        f"at {100 * geometry.resolution_m:.2f} cm a pixel ({geometry.width} x "
        f"{geometry.height} px) the camera is too coarse for markers (they need "
        f"{100 * MARKER_RESOLUTION_M:.1f} cm a pixel or finer): use 640 x 480 or more for "
        "a 4 x 3 m workspace"
    )
