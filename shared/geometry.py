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
