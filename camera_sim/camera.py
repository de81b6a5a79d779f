"""The overhead camera: what a webcam above the workspace would see.

A frame is the static workspace (a textured floor under a mild lighting gradient, and
the obstacles, seen through a slightly soft lens) with the UGV drawn at its true pose,
then sensor noise and JPEG encoding. The UGV's top marking is a disc, yellow on its
front half and blue on its back half, so that both position and heading can be seen.
"""

from __future__ import annotations

import math
from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from camera_sim.scenes import Box, Pose, Round, Scene, draw_shapes
from shared.geometry import GridGeometry

UGV_RADIUS_M = 0.10
# BGR colours of the marking; the localizer looks for exactly these hues.
FRONT_BGR = (40.0, 200.0, 230.0)  # yellow
BACK_BGR = (200.0, 90.0, 40.0)  # blue
_SUPERSAMPLE = 4
_HALF_TURN = np.linspace(-math.pi / 2, math.pi / 2, 48)
_FULL_TURN = np.linspace(0.0, 2 * math.pi, 96, endpoint=False)
_NOISE_POOL = 12
OBSTACLE_BGR = (70.0, 75.0, 85.0)  # a dark brown-gray
MOVER_BGR = (60.0, 55.0, 120.0)  # a person's dark red coat: no hue the localizer seeks


@lru_cache(maxsize=8192)
def _marking(
    col16: int, row16: int, heading4: int, radius64: int, size: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Coverage (0-1) of the front and back halves of the marking in a size x size patch.

    The centre is at (col16 / 16, row16 / 16) in patch coordinates with pixel edges at
    integers; drawn at 4x and averaged down, so edges are anti-aliased.
    """
    s = _SUPERSAMPLE
    shift = 4
    k = 1 << shift
    cx, cy = col16 / 16 * s - 0.5, row16 / 16 * s - 0.5
    rad = radius64 / 64 * s
    theta = math.radians(heading4 / 4)

    def outline(angles: npt.NDArray[np.float64]) -> npt.NDArray[np.int32]:
        # World angles: x right, y up; image rows grow downward.
        pts = np.column_stack((cx + rad * np.cos(angles), cy - rad * np.sin(angles)))
        return np.rint(pts * k).astype(np.int32)

    disc = np.zeros((size * s, size * s), np.uint8)
    front = np.zeros_like(disc)
    cv2.fillPoly(disc, [outline(_FULL_TURN)], 255, cv2.LINE_8, shift)
    cv2.fillPoly(front, [outline(_HALF_TURN + theta)], 255, cv2.LINE_8, shift)
    back = cv2.subtract(disc, front)
    a_front = cv2.resize(front, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)
    a_back = cv2.resize(back, (size, size), interpolation=cv2.INTER_AREA).astype(np.float32)
    return a_front / np.float32(255), a_back / np.float32(255)


class CameraParams(BaseModel):
    """The reference camera of DESIGN.md section 4."""

    model_config = ConfigDict(frozen=True, extra="forbid")

    fps: float = Field(15.0, gt=0.0, le=120.0)
    noise_sigma: float = Field(3.0, ge=0.0, le=50.0)
    jpeg_quality: int = Field(85, ge=10, le=100)
    blur_sigma: float = Field(0.6, ge=0.0, le=3.0)
    texture_amplitude: float = Field(4.0, ge=0.0, le=40.0)
    ugv_radius_m: float = Field(UGV_RADIUS_M, gt=0.0)


def floor_and_obstacles(
    scene: Scene, params: CameraParams, seed: int = 0
) -> npt.NDArray[np.float32]:
    """The empty workspace as float32 BGR, before noise: floor texture, light, obstacles."""
    geo = scene.geometry
    h, w = geo.height, geo.width
    if scene.background is not None:
        return scene.background.astype(np.float32)
    rng = np.random.default_rng(seed + 7919)
    # A smooth random texture (a worn floor), far weaker than any obstacle's edge.
    texture = cv2.GaussianBlur(rng.normal(0.0, 1.0, (h, w)).astype(np.float32), (0, 0), 4.0)
    texture = texture * np.float32(params.texture_amplitude / max(float(texture.std()), 1e-6))
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    floor = 175.0 + 15.0 * (cols / w) - 10.0 * (rows / h) + texture
    image = np.repeat(floor[..., None], 3, axis=2) * np.array([1.0, 0.97, 0.94], np.float32)
    # Obstacles, anti-aliased by drawing at 4x and averaging down.
    s = _SUPERSAMPLE
    fine = np.zeros((h * s, w * s), np.uint8)
    draw_shapes(fine, scene.shapes, geo, s, 255)
    alpha = cv2.resize(fine, (w, h), interpolation=cv2.INTER_AREA).astype(np.float32) / 255.0
    obstacle = np.array(OBSTACLE_BGR, np.float32)
    image = image * (1.0 - alpha[..., None]) + obstacle * alpha[..., None]
    if params.blur_sigma > 0:
        image = cv2.GaussianBlur(image, (0, 0), params.blur_sigma)
    out: npt.NDArray[np.float32] = image.astype(np.float32)
    return out


def render(scene: Scene, noise_sigma: float = 3.0, seed: int = 0) -> npt.NDArray[np.uint8]:
    """The empty workspace as the camera sees it (no UGV, no JPEG): BGR uint8."""
    params = CameraParams(noise_sigma=noise_sigma)
    image = floor_and_obstacles(scene, params, seed)
    rng = np.random.default_rng(seed)
    image = image + rng.normal(0.0, noise_sigma, image.shape).astype(np.float32)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


def draw_ugv(
    image: npt.NDArray[np.float32],
    scene: Scene,
    pose: Pose,
    radius_m: float,
    origin: tuple[int, int] = (0, 0),
) -> None:
    """Blend the UGV's marking into a float32 BGR image in place, anti-aliased.

    ``image`` may be a patch of the frame whose top-left pixel is ``origin``.
    """
    geo = scene.geometry
    x, y, theta = pose
    col = x / geo.resolution_m  # continuous image coordinates, pixel edges at integers
    row = geo.height - y / geo.resolution_m
    radius = radius_m / geo.resolution_m
    half = int(math.ceil(radius)) + 2
    row -= origin[0]
    col -= origin[1]
    r0, c0 = int(math.floor(row)) - half, int(math.floor(col)) - half
    size = 2 * half + 1
    # Quantising the sub-pixel offset to 1/16 px and the heading to 1/4 degree is far
    # below the camera's noise, and lets a moving UGV reuse its rendered marking.
    a_front, a_back = _marking(
        round((col - c0) * 16),
        round((row - r0) * 16),
        round(math.degrees(theta) * 4) % 1440,
        round(radius * 64),
        size,
    )
    # Clip the patch to the image.
    h, w = image.shape[:2]
    top, left = max(r0, 0), max(c0, 0)
    bottom, right = min(r0 + size, h), min(c0 + size, w)
    if bottom <= top or right <= left:
        return
    pa = a_front[top - r0 : bottom - r0, left - c0 : right - c0, None]
    pb = a_back[top - r0 : bottom - r0, left - c0 : right - c0, None]
    region = image[top:bottom, left:right]
    region *= 1.0 - pa - pb
    region += pa * np.array(FRONT_BGR, np.float32) + pb * np.array(BACK_BGR, np.float32)


def _to_uint8(image: npt.NDArray[np.float32]) -> npt.NDArray[np.uint8]:
    # cv2's saturating conversion rounds and clips in one pass (no negative input).
    out = cv2.convertScaleAbs(np.maximum(image, 0.0))
    return np.asarray(out, dtype=np.uint8)


class Camera:
    """Renders frames of one scene; deterministic for a seed.

    Sensor noise comes from a pool of pre-drawn noise fields, one picked per frame, which
    keeps a frame cheap enough for the virtual-time harness.
    """

    def __init__(self, scene: Scene, params: CameraParams | None = None, seed: int = 0):
        self.scene = scene
        self.params = params or CameraParams()
        self.background = floor_and_obstacles(scene, self.params, seed)
        self._rng = np.random.default_rng(seed)
        sigma = self.params.noise_sigma
        self._noise = [
            self._rng.standard_normal(self.background.shape, dtype=np.float32) * np.float32(sigma)
            for _ in range(_NOISE_POOL)
        ]
        # Noisy empty frames, ready as uint8: a frame only re-renders the UGV's patch.
        self._noisy = [_to_uint8(self.background + n) for n in self._noise]

    def empty_frame(self) -> npt.NDArray[np.uint8]:
        """The empty workspace as the camera sees it: no UGV, no movers (what a user
        uploads as the workspace image)."""
        return self._noisy[int(self._rng.integers(_NOISE_POOL))].copy()

    def frame(self, pose: Pose | None, t_s: float = 0.0) -> npt.NDArray[np.uint8]:
        """The frame as BGR uint8, before compression (``pose`` None: no UGV in view),
        with the scene's movers where they are ``t_s`` seconds after the run started."""
        k = int(self._rng.integers(_NOISE_POOL))
        image = self._noisy[k].copy()
        clean = self._draw_movers(image, k, t_s) if self.scene.movers else self.background
        if pose is None:
            return image
        geo = self.scene.geometry
        row, col = geo.world_to_pixel(pose[0], pose[1])
        half = int(self.params.ugv_radius_m / geo.resolution_m) + 5
        top, left = max(int(row) - half, 0), max(int(col) - half, 0)
        bottom = min(int(row) + half + 1, image.shape[0])
        right = min(int(col) + half + 1, image.shape[1])
        if bottom <= top or right <= left:
            return image
        # Redo this patch from the clean background: UGV, lens blur, then noise.
        patch = clean[top:bottom, left:right].copy()
        draw_ugv(patch, self.scene, pose, self.params.ugv_radius_m, origin=(top, left))
        if self.params.blur_sigma > 0:
            patch = np.asarray(cv2.GaussianBlur(patch, (0, 0), self.params.blur_sigma), np.float32)
        image[top:bottom, left:right] = _to_uint8(patch + self._noise[k][top:bottom, left:right])
        return image

    def _draw_movers(
        self, image: npt.NDArray[np.uint8], k: int, t_s: float
    ) -> npt.NDArray[np.float32]:
        """Draw the movers in view into ``image`` (noise pool entry ``k``); returns the
        clean background with them in it, for the UGV's patch to be drawn over."""
        geo = self.scene.geometry
        res = geo.resolution_m
        pad = 3  # room for the lens blur
        shapes: list[Box | Round] = []
        box = [geo.height, geo.width, 0, 0]  # top, left, bottom, right of what they cover
        for shape in self.scene.movers_at(t_s):
            hw, hh = (shape.r, shape.r) if isinstance(shape, Round) else (shape.w / 2, shape.h / 2)
            top = max(int((geo.height * res - shape.y - hh) / res) - pad, 0)
            left = max(int((shape.x - hw) / res) - pad, 0)
            bottom = min(int(math.ceil((geo.height * res - shape.y + hh) / res)) + pad, geo.height)
            right = min(int(math.ceil((shape.x + hw) / res)) + pad, geo.width)
            if bottom > top and right > left:
                shapes.append(shape)
                box = [min(box[0], top), min(box[1], left), max(box[2], bottom), max(box[3], right)]
        if not shapes:
            return self.background  # every mover is out of view
        top, left, bottom, right = box
        # Draw in the covered region only, at 4x: the shapes moved into its frame.
        sub = GridGeometry(bottom - top, right - left, res)
        dx, dy = -left * res, -(geo.height - bottom) * res
        moved = tuple(
            Round(m.x + dx, m.y + dy, m.r)
            if isinstance(m, Round)
            else Box(m.x + dx, m.y + dy, m.w, m.h)
            for m in shapes
        )
        s = _SUPERSAMPLE
        fine = np.zeros((sub.height * s, sub.width * s), np.uint8)
        draw_shapes(fine, moved, sub, s, 255)
        alpha = cv2.resize(fine, (sub.width, sub.height), interpolation=cv2.INTER_AREA)
        alpha = alpha.astype(np.float32) / 255.0
        clean = self.background.copy()
        patch = clean[top:bottom, left:right]
        patch *= 1.0 - alpha[..., None]
        patch += alpha[..., None] * np.array(MOVER_BGR, np.float32)
        if self.params.blur_sigma > 0:
            blurred = cv2.GaussianBlur(patch, (0, 0), self.params.blur_sigma)
            clean[top:bottom, left:right] = blurred
        image[top:bottom, left:right] = _to_uint8(
            clean[top:bottom, left:right] + self._noise[k][top:bottom, left:right]
        )
        return clean

    def jpeg(self, pose: Pose | None, t_s: float = 0.0) -> bytes:
        """The frame JPEG-encoded at the camera's quality: what goes over the wire."""
        return self.jpeg_of(self.frame(pose, t_s))

    def jpeg_of(self, image: npt.NDArray[np.uint8]) -> bytes:
        """An image JPEG-encoded at the camera's quality."""
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.params.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return bytes(data.tobytes())
