"""Independent checks of a solved field, straight from its stored log u."""

import numpy as np

STEPS = ((0, 1), (0, -1), (1, 0), (-1, 0))


def neighbour_logs(log_u):
    """log u of each cell's four neighbours (-inf off the grid), as four arrays."""
    h, w = log_u.shape
    padded = np.pad(log_u, 1, constant_values=-np.inf)
    return [padded[1 + dr : 1 + dr + h, 1 + dc : 1 + dc + w] for dr, dc in STEPS]


def relative_harmonic_residual(log_u, goal):
    """|sum of neighbour u / u - 4| / 4 at every cell with u > 0 but the goal."""
    with np.errstate(invalid="ignore"):
        total = sum(
            np.where(np.isfinite(nb), np.exp(nb - log_u), 0.0) for nb in neighbour_logs(log_u)
        )
    mask = np.isfinite(log_u)
    mask[goal] = False
    return (np.abs(total - 4.0) / 4.0)[mask]


def local_maxima(log_u):
    """Cells with u > 0 and no neighbour of larger u, as a list of [row, col]."""
    best = np.maximum.reduce(neighbour_logs(log_u))
    return np.argwhere(np.isfinite(log_u) & (best <= log_u)).tolist()
