"""The overhead camera: what a webcam above the workspace would see.

A frame is the static workspace (a textured floor under a mild lighting gradient, and
the obstacles, seen through a slightly soft lens) with the UGV drawn at its true pose,
then sensor noise and JPEG encoding. A lone UGV's top marking is a disc, yellow on its
front half and blue on its back half, so that both position and heading can be seen. A
fleet's UGVs each carry an ArUco marker instead (``shared/markers.py``): a white disc of
the body's radius with the marker's square in its middle, its top edge to the front.
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt
from pydantic import BaseModel, ConfigDict, Field

from camera_sim.scenes import Box, Pose, Round, Scene, draw_shapes
from shared.geometry import GridGeometry
from shared.markers import MARKER_SIDE_M, marker_cells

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
# A marked UGV's top: off-white and off-black, so that sensor noise does not clip.
WHITE_BGR = (235.0, 235.0, 235.0)
BLACK_BGR = (25.0, 25.0, 25.0)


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


@lru_cache(maxsize=1024)  # a patch is 11 KB at 640 x 480, 40 KB at 1280 x 960
def _marked(
    col16: int, row16: int, heading4: int, radius64: int, side64: int, marker: int, size: int
) -> tuple[npt.NDArray[np.float32], npt.NDArray[np.float32]]:
    """Coverage (0-1) of the white and the black parts of a marked UGV's top in a
    size x size patch: a disc of radius ``radius64 / 64`` px and, in its middle, the
    ArUco ``marker``'s square of side ``side64 / 64`` px turned to the heading, its top
    row to the front.

    As in :func:`_marking`: the centre is at (col16 / 16, row16 / 16) in patch
    coordinates with pixel edges at integers; sampled at 4 x 4 points a pixel and
    averaged down, so edges are anti-aliased.
    """
    s = _SUPERSAMPLE
    fine = (np.arange(size * s, dtype=np.float64) + 0.5) / s  # sample points, patch coords
    dc = fine[None, :] - col16 / 16
    dr = fine[:, None] - row16 / 16
    theta = math.radians(heading4 / 4)
    # The UGV's front and its right in image (col, row) coordinates; rows grow downward.
    front_c, front_r = math.cos(theta), -math.sin(theta)
    right_c, right_r = math.sin(theta), math.cos(theta)
    cells = marker_cells(marker)
    n = cells.shape[0]
    cell = side64 / 64 / n
    # Marker coordinates in cells: u to its right, v down from its top (front) edge.
    u = (dc * right_c + dr * right_r) / cell + n / 2
    v = -(dc * front_c + dr * front_r) / cell + n / 2
    square = (u >= 0) & (u < n) & (v >= 0) & (v < n)
    iu = np.clip(np.floor(u).astype(np.intp), 0, n - 1)
    iv = np.clip(np.floor(v).astype(np.intp), 0, n - 1)
    black = square & (cells[iv, iu] == 0)
    disc = dc**2 + dr**2 <= (radius64 / 64) ** 2
    white = (disc | square) & ~black

    def coverage(mask: npt.NDArray[np.bool_]) -> npt.NDArray[np.float32]:
        out = mask.reshape(size, s, size, s).mean(axis=(1, 3), dtype=np.float32)
        return np.asarray(out, dtype=np.float32)

    return coverage(white), coverage(black)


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
    _blend(image, r0, c0, size, (a_front, FRONT_BGR), (a_back, BACK_BGR))


def _blend(
    image: npt.NDArray[np.float32],
    r0: int,
    c0: int,
    size: int,
    *layers: tuple[npt.NDArray[np.float32], tuple[float, float, float]],
) -> None:
    """Blend coverage patches (each 0-1, ``size`` square, its top-left pixel at (r0,
    c0)) of these colours into ``image`` in place, clipped to the image."""
    h, w = image.shape[:2]
    top, left = max(r0, 0), max(c0, 0)
    bottom, right = min(r0 + size, h), min(c0 + size, w)
    if bottom <= top or right <= left:
        return
    cut = [(a[top - r0 : bottom - r0, left - c0 : right - c0, None], bgr) for a, bgr in layers]
    region = image[top:bottom, left:right]
    region *= 1.0 - sum(a for a, _ in cut)
    region += sum(a * np.array(bgr, np.float32) for a, bgr in cut)


def draw_marked_ugv(
    image: npt.NDArray[np.float32],
    scene: Scene,
    pose: Pose,
    marker: int,
    radius_m: float,
    origin: tuple[int, int] = (0, 0),
) -> None:
    """Blend a marked UGV's top (``shared/markers.py``: a white disc of ``radius_m``,
    ArUco ``marker``'s square of side ``MARKER_SIDE_M`` in its middle, the marker's top
    edge to the front) into a float32 BGR image in place, anti-aliased.

    ``image`` may be a patch of the frame whose top-left pixel is ``origin``.
    """
    geo = scene.geometry
    x, y, theta = pose
    col = x / geo.resolution_m - origin[1]  # continuous coordinates, pixel edges at integers
    row = geo.height - y / geo.resolution_m - origin[0]
    radius = radius_m / geo.resolution_m
    side = MARKER_SIDE_M / geo.resolution_m
    half = int(math.ceil(max(radius, side / math.sqrt(2)))) + 2
    r0, c0 = int(math.floor(row)) - half, int(math.floor(col)) - half
    size = 2 * half + 1
    # Quantised as for the disc marking: 1/16 px and 1/4 degree, far below the noise.
    a_white, a_black = _marked(
        round((col - c0) * 16),
        round((row - r0) * 16),
        round(math.degrees(theta) * 4) % 1440,
        round(radius * 64),
        round(side * 64),
        marker,
        size,
    )
    _blend(image, r0, c0, size, (a_white, WHITE_BGR), (a_black, BLACK_BGR))


def _to_uint8(image: npt.NDArray[np.float32]) -> npt.NDArray[np.uint8]:
    # cv2's saturating conversion rounds and clips in one pass (no negative input).
    out = cv2.convertScaleAbs(np.maximum(image, 0.0))
    return np.asarray(out, dtype=np.uint8)


def _merge_overlapping(
    groups: list[tuple[list[int], list[tuple[Pose, int | None]]]],
) -> list[tuple[list[int], list[tuple[Pose, int | None]]]]:
    """Patches (top, left, bottom, right) with the UGVs drawn in them, those that
    overlap merged into their bounding box until none overlaps another (so that no
    patch overwrites a UGV another drew)."""
    merged = True
    while merged:
        merged = False
        for i in range(len(groups)):
            for j in range(i + 1, len(groups)):
                a, b = groups[i][0], groups[j][0]
                if a[0] < b[2] and b[0] < a[2] and a[1] < b[3] and b[1] < a[3]:
                    box = [min(a[0], b[0]), min(a[1], b[1]), max(a[2], b[2]), max(a[3], b[3])]
                    groups[i] = (box, groups[i][1] + groups[j][1])
                    del groups[j]
                    merged = True
                    break
            if merged:
                break
    return groups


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
        with the scene's movers where they are ``t_s`` seconds after the run started.
        The UGV carries the disc marking (yellow front, blue back)."""
        return self.frame_ugvs([] if pose is None else [(pose, None)], t_s)

    def frame_ugvs(
        self, ugvs: Sequence[tuple[Pose, int | None]], t_s: float = 0.0
    ) -> npt.NDArray[np.uint8]:
        """The frame as BGR uint8 with every UGV of ``ugvs`` in it, each ``(pose,
        marker)``: ArUco ``marker`` on a white disc, or for None the disc marking of
        :meth:`frame`; movers where they are ``t_s`` seconds after the run started.

        Each UGV's patch is redone from the clean background (marking, lens blur, then
        noise); patches that overlap are done as one, their union's bounding box.
        """
        k = int(self._rng.integers(_NOISE_POOL))
        image = self._noisy[k].copy()
        clean = self._draw_movers(image, k, t_s) if self.scene.movers else self.background
        geo = self.scene.geometry
        radius_px = self.params.ugv_radius_m / geo.resolution_m
        half = int(max(radius_px, MARKER_SIDE_M / geo.resolution_m / math.sqrt(2))) + 5
        groups: list[tuple[list[int], list[tuple[Pose, int | None]]]] = []
        for pose, marker in ugvs:
            row, col = geo.world_to_pixel(pose[0], pose[1])
            # The disc marking's patch as it has always been (frames stay bit-identical).
            h = int(radius_px) + 5 if marker is None else half
            top, left = max(int(row) - h, 0), max(int(col) - h, 0)
            bottom = min(int(row) + h + 1, image.shape[0])
            right = min(int(col) + h + 1, image.shape[1])
            if bottom <= top or right <= left:
                continue  # out of view
            groups.append(([top, left, bottom, right], [(pose, marker)]))
        groups = _merge_overlapping(groups)
        for (top, left, bottom, right), members in groups:
            patch = clean[top:bottom, left:right].copy()
            for pose, marker in members:
                if marker is None:
                    draw_ugv(patch, self.scene, pose, self.params.ugv_radius_m, (top, left))
                else:
                    draw_marked_ugv(
                        patch, self.scene, pose, marker, self.params.ugv_radius_m, (top, left)
                    )
            if self.params.blur_sigma > 0:
                patch = np.asarray(
                    cv2.GaussianBlur(patch, (0, 0), self.params.blur_sigma), np.float32
                )
            image[top:bottom, left:right] = _to_uint8(
                patch + self._noise[k][top:bottom, left:right]
            )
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

    def jpeg_ugvs(self, ugvs: Sequence[tuple[Pose, int | None]], t_s: float = 0.0) -> bytes:
        """:meth:`frame_ugvs` JPEG-encoded at the camera's quality."""
        return self.jpeg_of(self.frame_ugvs(ugvs, t_s))

    def jpeg_of(self, image: npt.NDArray[np.uint8]) -> bytes:
        """An image JPEG-encoded at the camera's quality."""
        ok, data = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, self.params.jpeg_quality])
        if not ok:
            raise RuntimeError("JPEG encoding failed")
        return bytes(data.tobytes())
