"""Generated grid mazes with corridors one cell wide, for tests and benchmarks.

A maze of ``n x m`` rooms is a (2n+1) x (2m+1) grid: rooms at odd (row, col), walls
between them, and a spanning tree of passages. It is "perfect": exactly one path joins
any two free cells, which makes u decay by a factor of about 2 - sqrt(3) per cell along
a corridor.
"""

from __future__ import annotations

from typing import Literal

import numpy as np
import numpy.typing as npt

Algorithm = Literal["prim", "backtracker"]


def perfect_maze(
    rooms_h: int, rooms_w: int, seed: int = 0, algorithm: Algorithm = "prim"
) -> npt.NDArray[np.bool_]:
    """Free-cell mask of a perfect maze with 1-cell corridors.

    ``prim`` (randomised Prim) gives short, bushy branches; ``backtracker`` (depth-first)
    gives very long winding corridors, the harder case for a harmonic field.
    """
    if rooms_h < 1 or rooms_w < 1:
        raise ValueError("a maze needs at least one room")
    rng = np.random.default_rng(seed)
    free = np.zeros((2 * rooms_h + 1, 2 * rooms_w + 1), dtype=bool)
    seen = np.zeros((rooms_h, rooms_w), dtype=bool)
    steps = ((0, 1), (0, -1), (1, 0), (-1, 0))

    def open_room(r: int, c: int) -> None:
        seen[r, c] = True
        free[2 * r + 1, 2 * c + 1] = True

    def link(r: int, c: int, r2: int, c2: int) -> None:
        free[r + r2 + 1, c + c2 + 1] = True

    open_room(0, 0)
    if algorithm == "backtracker":
        stack = [(0, 0)]
        while stack:
            r, c = stack[-1]
            options = [
                (r + dr, c + dc)
                for dr, dc in steps
                if 0 <= r + dr < rooms_h and 0 <= c + dc < rooms_w and not seen[r + dr, c + dc]
            ]
            if not options:
                stack.pop()
                continue
            r2, c2 = options[int(rng.integers(len(options)))]
            link(r, c, r2, c2)
            open_room(r2, c2)
            stack.append((r2, c2))
    elif algorithm == "prim":
        frontier = [(0, 0, dr, dc) for dr, dc in steps]
        while frontier:
            i = int(rng.integers(len(frontier)))
            frontier[i], frontier[-1] = frontier[-1], frontier[i]
            r, c, dr, dc = frontier.pop()
            r2, c2 = r + dr, c + dc
            if not (0 <= r2 < rooms_h and 0 <= c2 < rooms_w) or seen[r2, c2]:
                continue
            link(r, c, r2, c2)
            open_room(r2, c2)
            frontier.extend((r2, c2, a, b) for a, b in steps)
    else:
        raise ValueError(f"unknown maze algorithm {algorithm!r}")
    return free
