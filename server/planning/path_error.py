"""The paper's distance error: how far a position lies from the ideal path."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt


def distance_to_path(point: tuple[float, float], path: npt.NDArray[np.float64]) -> float:
    """Distance from a point to a polyline of (x, y) vertices (the paper's distance error,
    section IV: from the UGV to the ideal reference path)."""
    if len(path) == 1:
        return float(np.hypot(*(path[0] - point)))
    a, b = path[:-1], path[1:]
    ab = b - a
    ap = np.asarray(point) - a
    denom = np.maximum((ab**2).sum(axis=1), 1e-18)
    t = np.clip((ap * ab).sum(axis=1) / denom, 0.0, 1.0)
    nearest = a + ab * t[:, None]
    return float(np.min(np.hypot(*(nearest - point).T)))
