"""Loading a planning map from a file: a Moving AI grid map or a workspace image.

This is the I/O shell around the pure parsers and the vision core.
"""

from __future__ import annotations

from dataclasses import dataclass
from pathlib import Path

import numpy as np
import numpy.typing as npt

from server.vision.edges import EdgeParams, detect_edges
from server.vision.obstacles import ObstacleMap, ObstacleParams, build_obstacle_map
from shared.errors import BadImage, BadMap
from shared.files import read_input
from shared.geometry import GridGeometry
from shared.gridmap import parse_octile_map
from shared.images import decode_image

IMAGE_SUFFIXES = (".png", ".jpg", ".jpeg")


@dataclass(frozen=True)
class LoadedMap:
    """A free-cell mask ready to plan on, and where it came from."""

    free: npt.NDArray[np.bool_]
    kind: str  # "grid" or "image"
    geometry: GridGeometry | None = None
    obstacles: ObstacleMap | None = None


def read_bytes(path: Path) -> bytes:
    return read_input(path, "a map file")


def load_map(
    path: Path,
    workspace_size_m: tuple[float, float] = (4.0, 3.0),
    edge_params: EdgeParams | None = None,
    obstacle_params: ObstacleParams | None = None,
) -> LoadedMap:
    """A ``.map`` file is solved exactly as given; an image goes through the edge detector."""
    data = read_bytes(path)
    if path.suffix.lower() == ".map" or data.startswith(b"type "):
        try:
            text = data.decode("ascii")
        except UnicodeDecodeError as exc:
            raise BadMap(f"{path}: not a text file, so not a Moving AI map") from exc
        try:
            return LoadedMap(parse_octile_map(text), "grid")
        except BadMap as err:
            raise BadMap(f"{path}: {err}") from err
    try:
        image = decode_image(data)
    except BadImage as err:
        raise BadImage(f"{path}: {err}") from err
    return image_map(image, workspace_size_m, edge_params, obstacle_params)


def image_map(
    image: npt.NDArray[np.uint8],
    workspace_size_m: tuple[float, float] = (4.0, 3.0),
    edge_params: EdgeParams | None = None,
    obstacle_params: ObstacleParams | None = None,
) -> LoadedMap:
    """The configuration space of a workspace image."""
    geometry = GridGeometry.from_workspace_size(image.shape[0], image.shape[1], workspace_size_m)
    obstacles = build_obstacle_map(detect_edges(image, edge_params), geometry, obstacle_params)
    return LoadedMap(obstacles.free, "image", geometry, obstacles)
