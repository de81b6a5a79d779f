"""The paper's distance error: how far a position lies from the ideal path."""

from __future__ import annotations

import numpy as np
import numpy.typing as npt
from scipy.spatial import cKDTree

# Below this many point-segment pairs one dense pass is quicker than building a tree.
_DENSE_PAIRS = 50_000


def _segment_distances(
    pts: npt.NDArray[np.float64], a: npt.NDArray[np.float64], ab: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Distance from pts[i] to the segment a[i] -> a[i] + ab[i], for each i."""
    ap = pts - a
    t = np.clip(
        np.einsum("ik,ik->i", ap, ab) / np.maximum(np.einsum("ik,ik->i", ab, ab), 1e-18), 0, 1
    )
    gap = ap - t[:, None] * ab
    return np.asarray(np.sqrt(np.einsum("ik,ik->i", gap, gap)), dtype=np.float64)


def distances_to_path(
    points: npt.ArrayLike, path: npt.NDArray[np.float64]
) -> npt.NDArray[np.float64]:
    """Distance from each of the (x, y) ``points`` to a polyline of (x, y) vertices: the
    paper's distance error (section IV), from the UGV to the ideal reference path.

    Exact, without testing every segment against every point: if a point's nearest
    vertex is d away, its nearest path point is no farther than d, and lies within half
    a segment of some vertex, so only segments next to vertices within d + L_max / 2
    can hold it.
    """
    pts = np.asarray(points, dtype=np.float64).reshape(-1, 2)
    path = np.asarray(path, dtype=np.float64).reshape(-1, 2)
    if len(path) == 0:
        raise ValueError("the path has no vertices")
    if len(path) == 1 or len(pts) == 0:
        return np.asarray(np.hypot(*(pts - path[0]).T), dtype=np.float64)
    a, ab = path[:-1], np.diff(path, axis=0)
    n_seg = len(a)
    if len(pts) * n_seg <= _DENSE_PAIRS:
        owner = np.repeat(np.arange(len(pts)), n_seg)
        seg = np.tile(np.arange(n_seg), len(pts))
        pairs = _segment_distances(pts[owner], a[seg], ab[seg])
        return np.asarray(pairs.reshape(len(pts), n_seg).min(axis=1), dtype=np.float64)
    tree = cKDTree(path)
    nearest_vertex, _ = tree.query(pts)
    reach = nearest_vertex + 0.5 * float(np.hypot(*ab.T).max()) + 1e-12
    near = tree.query_ball_point(pts, reach)
    counts = np.fromiter((len(c) for c in near), dtype=np.intp, count=len(pts))
    vertex = np.concatenate([np.asarray(c, dtype=np.intp) for c in near])
    owner = np.repeat(np.arange(len(pts)), counts)
    # The segments on either side of each candidate vertex.
    seg, owner = np.concatenate([vertex - 1, vertex]), np.concatenate([owner, owner])
    keep = (seg >= 0) & (seg < n_seg)
    seg, owner = seg[keep], owner[keep]
    out = np.full(len(pts), np.inf)
    np.minimum.at(out, owner, _segment_distances(pts[owner], a[seg], ab[seg]))
    return out


def distance_to_path(point: tuple[float, float], path: npt.NDArray[np.float64]) -> float:
    """The distance error of one position (see :func:`distances_to_path`)."""
    return float(distances_to_path(point, path)[0])
