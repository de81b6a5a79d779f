"""Moving AI grid maps (``type octile``), parsed from text.

The format: a header of ``type octile``, ``height H``, ``width W``, the line ``map``,
then H rows of W characters. Here ``.`` is free and every other character is blocked,
so that a map is solved exactly as given.
"""

from __future__ import annotations

import numpy as np
import numpy.typing as npt

from shared.errors import BadMap

MAX_CELLS = 16_000_000


def parse_octile_map(text: str) -> npt.NDArray[np.bool_]:
    """Return the free-cell mask (H x W, True = free) of a Moving AI map."""
    lines = text.splitlines()
    header: dict[str, str] = {}
    body_start = None
    for i, line in enumerate(lines[:10]):
        parts = line.strip().split()
        if not parts:
            continue
        if parts[0] == "map":
            body_start = i + 1
            break
        if len(parts) != 2:
            raise BadMap(f"header line {i + 1} is not 'key value': {line.strip()[:60]!r}")
        header[parts[0]] = parts[1]
    if body_start is None:
        raise BadMap("no 'map' line in the first 10 lines: not a Moving AI map")
    if header.get("type") != "octile":
        raise BadMap(f"map type must be 'octile', got {header.get('type')!r}")
    try:
        height, width = int(header["height"]), int(header["width"])
    except (KeyError, ValueError) as exc:
        raise BadMap("header must give integer 'height' and 'width'") from exc
    if height <= 0 or width <= 0 or height * width > MAX_CELLS:
        raise BadMap(f"map size {height}x{width} is out of range (1 to {MAX_CELLS} cells)")
    rows = lines[body_start : body_start + height]
    if len(rows) != height:
        raise BadMap(f"header says {height} rows, the file has {len(rows)}")
    free = np.zeros((height, width), dtype=bool)
    for r, row in enumerate(rows):
        row = row.rstrip("\r\n")
        if len(row) != width:
            raise BadMap(f"row {r} has {len(row)} cells, header says {width}")
        free[r] = np.frombuffer(row.encode("latin-1", "replace"), dtype=np.uint8) == ord(".")
    return free


def format_octile_map(free: npt.NDArray[np.bool_]) -> str:
    """Write a free-cell mask as a Moving AI map (``.`` free, ``@`` blocked)."""
    h, w = free.shape
    body = "\n".join("".join("." if f else "@" for f in row) for row in free)
    return f"type octile\nheight {h}\nwidth {w}\nmap\n{body}\n"
