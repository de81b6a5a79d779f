"""A finished run's metrics, from its stored samples (pure: no I/O)."""

from __future__ import annotations

import itertools
import math
from collections.abc import Sequence
from statistics import median
from typing import Any

import numpy as np
import numpy.typing as npt

from server.planning.path_error import distances_to_path


def _positions(samples: Sequence[dict[str, Any]], kx: str, ky: str) -> list[tuple[float, float]]:
    return [(s[kx], s[ky]) for s in samples if s.get(kx) is not None and s.get(ky) is not None]


def _median(samples: Sequence[dict[str, Any]], key: str) -> float | None:
    values = [s[key] for s in samples if s.get(key) is not None]
    return float(median(values)) if values else None


def _time_in(samples: Sequence[dict[str, Any]], state: str) -> float:
    """Time spent in ``state``: each sample in it counts until the next sample."""
    return float(
        sum(b["t"] - a["t"] for a, b in itertools.pairwise(samples) if a.get("state") == state)
    )


def summarize(
    samples: Sequence[dict[str, Any]], reference: npt.NDArray[np.float64] | None
) -> dict[str, Any]:
    """Duration, distance driven, distance error to the ideal path (paper section IV) and
    the delays of a run. The error is scored on the true pose where the simulation
    reported one, else on the estimate; ``scored_on`` says which."""
    truth = _positions(samples, "true_x", "true_y")
    estimate = _positions(samples, "est_x", "est_y")
    track, scored_on = (truth, "truth") if truth else (estimate, "estimate")
    out: dict[str, Any] = {
        "samples": len(samples),
        "duration_s": samples[-1]["t"] - samples[0]["t"] if len(samples) > 1 else 0.0,
        "driven_m": float(sum(math.dist(a, b) for a, b in itertools.pairwise(track))),
        "scored_on": scored_on if track else None,
        "err_mean_cm": None,
        "err_max_cm": None,
        "rtt_median_s": _median(samples, "rtt_s"),
        "loop_delay_median_s": _median(samples, "loop_delay_s"),
        "camera_latency_median_s": _median(samples, "camera_latency_s"),
        "gain_median": _median(samples, "gain"),
        "blocked_s": _time_in(samples, "blocked"),
    }
    if track and reference is not None and len(reference) > 0:
        errors = distances_to_path(track, reference)
        out["err_mean_cm"] = 100.0 * float(np.mean(errors))
        out["err_max_cm"] = 100.0 * float(np.max(errors))
    return out
