"""The fiducial markers a fleet's UGVs carry on top, as both the camera and the server
know them: OpenCV's ArUco ``DICT_4X4_50`` (cv2.aruco, the field's convention).

A UGV's top is a white disc of its body's radius with one marker square in the middle,
``MARKER_SIDE_M`` on a side (the largest square the 0.10 m disc holds, less a quiet
margin). The marker's top edge (its corners 0 -> 1, in OpenCV's order) faces the UGV's
front, so the heading points from the middle of the bottom edge to that of the top.

Markers 0 to ``MAX_UGV_MARKER`` name UGVs; ``CORNER_MARKERS`` are the four printed at the
workspace's corners for calibrating a real camera (``docs/camera.md``).
"""

from __future__ import annotations

from functools import lru_cache

import cv2
import numpy as np
import numpy.typing as npt

from shared.errors import InvalidParameter

DICTIONARY_ID = cv2.aruco.DICT_4X4_50
DICTIONARY_NAME = "DICT_4X4_50"
DICTIONARY_SIZE = 50
MARKER_BITS = 4  # data cells a side; with the black border, 6 cells a side
MARKER_SIDE_M = 0.13
MAX_UGV_MARKER = 15  # 16 UGVs at most (the server's max_ugvs limit)
# bottom-left, bottom-right, top-right, top-left of the workspace
CORNER_MARKERS = (46, 47, 48, 49)


@lru_cache(maxsize=1)
def dictionary() -> cv2.aruco.Dictionary:
    return cv2.aruco.getPredefinedDictionary(DICTIONARY_ID)


def check_marker(marker: int) -> int:
    """``marker`` if it names a UGV's marker; InvalidParameter saying why otherwise."""
    if not 0 <= marker <= MAX_UGV_MARKER:
        raise InvalidParameter(
            f"marker {marker} is not a UGV marker: UGVs carry {DICTIONARY_NAME} markers "
            f"0 to {MAX_UGV_MARKER}"
        )
    return marker


@lru_cache(maxsize=64)
def marker_cells(marker: int) -> npt.NDArray[np.uint8]:
    """The marker as (MARKER_BITS + 2) square cells, 0 black and 255 white, its top row
    first (the side that faces the UGV's front)."""
    if not 0 <= marker < DICTIONARY_SIZE:
        raise InvalidParameter(f"marker {marker} is not in {DICTIONARY_NAME} (0 to 49)")
    cells = MARKER_BITS + 2
    image = cv2.aruco.generateImageMarker(dictionary(), marker, cells, borderBits=1)
    out = np.asarray(image, dtype=np.uint8)
    out.setflags(write=False)
    return out
