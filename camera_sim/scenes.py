"""Workspace scenes with known obstacle geometry, rendered as an overhead camera sees them.

This first cut draws the floor and the obstacles; the UGV, texture and JPEG artefacts
come with the camera simulator (issue 3). Every scene knows its true obstacle mask,
so that edge maps and clearances can be scored against the truth.
"""

from __future__ import annotations

from dataclasses import dataclass

import cv2
import numpy as np
import numpy.typing as npt

from shared.geometry import GridGeometry

REFERENCE_GEOMETRY = GridGeometry(240, 320, 4.0 / 320)


@dataclass(frozen=True)
class Box:
    """An axis-aligned rectangular obstacle in world meters (centre and size)."""

    x: float
    y: float
    w: float
    h: float


@dataclass(frozen=True)
class Scene:
    """A workspace: its geometry, obstacles, and a start and goal that suit it (meters)."""

    name: str
    geometry: GridGeometry
    boxes: tuple[Box, ...]
    start_xy: tuple[float, float]
    goal_xy: tuple[float, float]

    def truth_mask(self) -> npt.NDArray[np.bool_]:
        """True on the pixels the obstacles cover."""
        mask = np.zeros((self.geometry.height, self.geometry.width), np.uint8)
        for box in self.boxes:
            r0, c0 = self.geometry.world_to_pixel(box.x - box.w / 2, box.y + box.h / 2)
            r1, c1 = self.geometry.world_to_pixel(box.x + box.w / 2, box.y - box.h / 2)
            # Pixel centres inside the box: round half-pixel edges inward.
            top, left = int(np.ceil(r0)), int(np.ceil(c0))
            bottom, right = int(np.floor(r1)), int(np.floor(c1))
            if bottom >= top and right >= left:
                mask[max(top, 0) : bottom + 1, max(left, 0) : right + 1] = 1
        return mask.astype(bool)


def render(scene: Scene, noise_sigma: float = 3.0, seed: int = 0) -> npt.NDArray[np.uint8]:
    """A BGR image of the scene: a lit floor, dark obstacles, Gaussian pixel noise."""
    h, w = scene.geometry.height, scene.geometry.width
    rows, cols = np.mgrid[0:h, 0:w].astype(np.float32)
    floor = 175.0 + 15.0 * (cols / w) - 10.0 * (rows / h)  # a mild lighting gradient
    sharp = np.where(scene.truth_mask(), 60.0, floor).astype(np.float32)
    gray = cv2.GaussianBlur(sharp, (0, 0), 0.7)  # the lens is not perfectly sharp
    rng = np.random.default_rng(seed)
    image = np.empty((h, w, 3), np.float32)
    tint = np.array([1.0, 0.97, 0.94], np.float32)  # B, G, R: a slightly warm light
    image[:] = gray[..., None] * tint
    image += rng.normal(0.0, noise_sigma, image.shape).astype(np.float32)
    return np.clip(np.rint(image), 0, 255).astype(np.uint8)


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
    return Scene("several-boxes", REFERENCE_GEOMETRY, boxes, (0.30, 0.30), (3.70, 2.00))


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
    return Scene(f"random-boxes-{seed}", geometry, boxes, (0.3, 0.3), (w_m - 0.3, h_m - 0.3))
