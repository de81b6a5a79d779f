"""A simulated tilted camera mount, for tests and experiments: what a camera that is not
straight above the workspace sees of it. Pure.

A :class:`Perspective` is given by where the workspace's four corners appear in the
camera's image. :meth:`Perspective.view` turns a rendered top-down frame (the workspace
filling the image, as :class:`camera_sim.camera.Camera` renders it) into that camera's
image, the room around the workspace a dark grey; :meth:`Perspective.calibration` is
the exact calibration of the mount (its four corner point pairs), so that
``calibration.rectify(perspective.view(image))`` gives ``image`` back, up to
interpolation.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from camera_sim.calibration import (
    DEFAULT_PIXELS,
    DEFAULT_SIZE_M,
    Calibration,
    PointPair,
)
from shared.errors import InvalidParameter

Image = npt.NDArray[np.uint8]
Corner = tuple[float, float]
ROOM_BGR = (70, 72, 75)  # the floor beyond the workspace, darker than the workspace's


@dataclass(frozen=True)
class Perspective:
    """A camera of ``size`` (width, height) px that sees the workspace's corners at
    ``corners`` (u, v) px: bottom-left, bottom-right, top-right, top-left, in OpenCV's
    pixel convention (the centre of the top-left pixel at (0, 0))."""

    corners: tuple[Corner, Corner, Corner, Corner]
    size: tuple[int, int]

    def __post_init__(self) -> None:
        if len(self.corners) != 4:
            raise InvalidParameter(f"a perspective needs 4 corners, not {len(self.corners)}")
        width, height = self.size
        if not (width > 0 and height > 0):
            raise InvalidParameter(f"a camera image of {width} x {height} px is empty")

    @classmethod
    def tilted(cls, width: int = 800, height: int = 600) -> Perspective:
        """A camera above the workspace's bottom edge, tilted to look up across it: the
        workspace a trapezoid, its far (top) edge narrower and squeezed. At 800 x 600
        the camera sees every part of a 320 x 240 px workspace rendering at a finer
        resolution than that rendering's (at least 1.2 camera px a rendered px)."""
        sx, sy = width / 800, height / 600
        corners = ((30.0, 585.0), (770.0, 585.0), (640.0, 45.0), (160.0, 45.0))
        return cls(
            tuple((u * sx, v * sy) for u, v in corners),  # type: ignore[arg-type]
            (width, height),
        )

    def calibration(
        self,
        size_m: tuple[float, float] = DEFAULT_SIZE_M,
        pixels: tuple[int, int] = DEFAULT_PIXELS,
    ) -> Calibration:
        """The mount's exact calibration: its corners' pixels paired with the
        workspace's corners."""
        w, h = size_m
        world = ((0.0, 0.0), (w, 0.0), (w, h), (0.0, h))
        points = tuple(
            PointPair(pixel=uv, world=xy) for uv, xy in zip(self.corners, world, strict=True)
        )
        return Calibration(size_m=size_m, pixels=pixels, camera_pixels=self.size, points=points)

    def homography_from(self, width: int, height: int) -> npt.NDArray[np.float64]:
        """The homography from a top-down image of ``width x height`` px (its outer
        pixel edges the workspace's edges) to this camera's image."""
        src = np.array(
            [
                [-0.5, height - 0.5],
                [width - 0.5, height - 0.5],
                [width - 0.5, -0.5],
                [-0.5, -0.5],
            ],
            np.float32,
        )
        dst = np.array(self.corners, np.float32)
        return np.asarray(cv2.getPerspectiveTransform(src, dst), np.float64)

    def view(self, top_down: Image) -> Image:
        """The camera's image of the workspace in ``top_down`` (BGR or gray, any size:
        the workspace fills it): bilinear, the room outside the workspace ``ROOM_BGR``."""
        height, width = top_down.shape[:2]
        H = self.homography_from(width, height)
        border = ROOM_BGR if top_down.ndim == 3 else int(np.mean(ROOM_BGR))
        out = cv2.warpPerspective(
            top_down,
            H,
            self.size,
            flags=cv2.INTER_LINEAR,
            borderMode=cv2.BORDER_CONSTANT,
            borderValue=border,
        )
        return np.asarray(out, np.uint8)
