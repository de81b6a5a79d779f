"""Finding the UGV in a camera frame: position and heading from pixels alone.

The UGV's top marking is a disc, yellow on the front half and blue on the back half.
The localizer scores each pixel for "blueness" (B above both G and R) and "yellowness"
(both G and R above B), finds the blob that holds both, and takes soft-weighted
centroids: of the whole disc for the position, and of each half for the heading, which
points from the blue centroid to the yellow one. Soft weights (a ramp instead of a hard
threshold) let edge pixels count in proportion, so the estimate is sub-pixel.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from shared.errors import IspaceError
from shared.geometry import GridGeometry

_SEAM_KERNEL = cv2.getStructuringElement(cv2.MORPH_ELLIPSE, (5, 5))


class UGVNotFound(IspaceError):
    """No UGV marking in the frame: the localizer says so rather than guess."""

    code = "ugv_not_found"


class LocalizerParams(BaseModel):
    """Colour ramps (score units: 0-255 channel differences) and the expected size."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    score_low: float = Field(20.0, ge=0.0)
    score_high: float = Field(70.0, gt=0.0)
    ugv_radius_m: float = Field(0.10, gt=0.0)
    min_area_fraction: float = Field(0.35, gt=0.0, le=1.0)
    max_area_fraction: float = Field(2.0, ge=1.0)


@dataclass(frozen=True, slots=True)
class PoseEstimate:
    """An estimated pose in the world frame, and where the disc lies in the image."""

    x: float
    y: float
    theta: float
    row: float
    col: float
    area_px: float


def colour_scores(
    image: npt.NDArray[np.uint8],
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Blue and yellow scores of a BGR image (positive where the hue matches)."""
    f = image.astype(np.float32)
    b, g, r = f[..., 0], f[..., 1], f[..., 2]
    blue = b - np.maximum(g, r)
    yellow = np.minimum(g, r) - b
    return blue, yellow


def localize(
    image: npt.NDArray[np.uint8],
    geometry: GridGeometry,
    params: LocalizerParams | None = None,
    hint: tuple[float, float] | None = None,
) -> PoseEstimate:
    """The UGV's pose in ``image`` (BGR); UGVNotFound when no marking is in view.

    ``hint`` (row, col), such as the last estimate, makes it look near there first and
    search the whole frame only if the UGV is not found nearby.
    """
    params = params or LocalizerParams()
    if image.ndim != 3 or image.shape[:2] != (geometry.height, geometry.width):
        raise UGVNotFound(
            f"frame of shape {image.shape} does not match the "
            f"{geometry.width}x{geometry.height} workspace"
        )
    if hint is not None:
        reach = int(params.ugv_radius_m / geometry.resolution_m) + 12
        top, left = max(int(hint[0]) - reach, 0), max(int(hint[1]) - reach, 0)
        bottom = min(int(hint[0]) + reach + 1, image.shape[0])
        right = min(int(hint[1]) + reach + 1, image.shape[1])
        if bottom - top > 2 * reach // 3 and right - left > 2 * reach // 3:
            try:
                return _find(image[top:bottom, left:right], top, left, geometry, params)
            except UGVNotFound:
                pass
    return _find(image, 0, 0, geometry, params)


def _find(
    image: npt.NDArray[np.uint8],
    top0: int,
    left0: int,
    geometry: GridGeometry,
    params: LocalizerParams,
) -> PoseEstimate:
    blue, yellow = colour_scores(image)
    span = params.score_high - params.score_low
    w_blue = np.clip((blue - params.score_low) / span, 0.0, 1.0)
    w_yellow = np.clip((yellow - params.score_low) / span, 0.0, 1.0)
    # Where the halves meet, colours mix into neither: close that seam into one blob.
    body = cv2.morphologyEx(
        ((w_blue + w_yellow) > 0.5).astype(np.uint8), cv2.MORPH_CLOSE, _SEAM_KERNEL
    )
    count, _, stats, _ = cv2.connectedComponentsWithStats(body, connectivity=8)
    expected = math.pi * (params.ugv_radius_m / geometry.resolution_m) ** 2
    best, best_score = -1, math.inf
    for k in range(1, count):
        area = stats[k, cv2.CC_STAT_AREA]
        if not (params.min_area_fraction * expected <= area <= params.max_area_fraction * expected):
            continue
        score = abs(math.log(area / expected))
        if score < best_score:
            best, best_score = k, score
    if best < 0:
        raise UGVNotFound("no blob of the UGV's colours and size is in the frame")
    x0, y0, w, h = (int(v) for v in stats[best, :4])
    pad = 3
    top, left = max(y0 - pad, 0), max(x0 - pad, 0)
    bottom, right = min(y0 + h + pad, image.shape[0]), min(x0 + w + pad, image.shape[1])
    wb = w_blue[top:bottom, left:right]
    wy = w_yellow[top:bottom, left:right]
    rows, cols = np.mgrid[top:bottom, left:right].astype(np.float64)
    sb, sy = float(wb.sum()), float(wy.sum())
    if sb < 0.1 * expected or sy < 0.1 * expected:
        raise UGVNotFound("a blob of the UGV's size is in view but half its marking is missing")
    total = sb + sy
    row = float(((wb + wy) * rows).sum() / total) + top0
    col = float(((wb + wy) * cols).sum() / total) + left0
    front_r, front_c = float((wy * rows).sum() / sy), float((wy * cols).sum() / sy)
    back_r, back_c = float((wb * rows).sum() / sb), float((wb * cols).sum() / sb)
    theta = math.atan2(-(front_r - back_r), front_c - back_c)  # rows grow downward
    x, y = geometry.pixel_to_world(row, col)
    return PoseEstimate(x, y, theta, row, col, total)
