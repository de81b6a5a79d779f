"""The benchmark maps, each with a fixed goal, built the same way on every run."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path

import cv2
import numpy as np
import numpy.typing as npt

from camera_sim.camera import render
from camera_sim.scenes import Scene, several_boxes
from server.maps import image_map
from shared.geometry import GridGeometry
from shared.gridmap import parse_octile_map
from shared.mazes import perfect_maze

SHARED_MAPS = Path(__file__).resolve().parents[1].parent / "shared" / "data" / "maps"


@dataclass(frozen=True)
class BenchMap:
    name: str
    free: npt.NDArray[np.bool_]
    goal: tuple[int, int]


def central_goal(free: npt.NDArray[np.bool_]) -> tuple[int, int]:
    """The free cell nearest the map's centre (ties broken by row-major order)."""
    cells = np.argwhere(free)
    centre = (np.array(free.shape) - 1) / 2
    k = int(np.argmin(((cells - centre) ** 2).sum(axis=1)))
    return int(cells[k, 0]), int(cells[k, 1])


def workspace(scale: int) -> BenchMap:
    """The dozen-box reference workspace through the edge detector, at 320x240 * scale."""
    base = several_boxes()
    geo = GridGeometry(240 * scale, 320 * scale, 4.0 / (320 * scale))
    scene = Scene(base.name, geo, base.shapes, base.start, base.goal_xy)
    free = image_map(render(scene), geo.size_m).free
    goal = geo.cell_of(*geo.world_to_pixel(*scene.goal_xy))
    return BenchMap(f"workspace-{geo.width}x{geo.height}", free, goal)


def maze(algorithm: str, seed: int = 1) -> BenchMap:
    """A 512x512 maze with 1-pixel corridors and its goal at the centre room."""
    free = np.zeros((512, 512), dtype=bool)
    free[:511, :511] = perfect_maze(255, 255, seed=seed, algorithm=algorithm)  # type: ignore[arg-type]
    return BenchMap(f"maze-512-1px-{algorithm}", free, (255, 255))


def shared_maps() -> Iterator[BenchMap]:
    if not SHARED_MAPS.is_dir():
        return
    for path in sorted(SHARED_MAPS.glob("*.map")):
        free = parse_octile_map(path.read_text())
        # The goal sits in the largest 4-connected region, so most cells can reach it.
        _, labels = cv2.connectedComponents(free.astype(np.uint8), connectivity=4)
        big = np.bincount(labels[free]).argmax()
        yield BenchMap(path.stem, free, central_goal(labels == big))


def all_maps() -> Iterator[BenchMap]:
    yield from shared_maps()
    for scale in (1, 2, 4):
        yield workspace(scale)
    yield maze("prim")
    yield maze("backtracker")
