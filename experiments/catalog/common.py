"""What every experiment module shares: the ``Experiment`` record and the statistics
and table helpers its report uses. Computing only: plots live in ``experiments.plots``."""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from experiments.plots import MeanSd, Series
from experiments.runner import RunSpec

Row = dict[str, Any]
"""One run's results: from memory (typed values) or read back from ``runs.csv``
(strings), so helpers accept both."""

NEAR_ZERO_DELAY = 0.001  # the paper's 0.1 ms
MAIN_SCENE = "several-boxes"


@dataclass(frozen=True)
class Experiment:
    name: str
    paper: str
    shows: str
    specs: Callable[[int, bool], list[RunSpec]]  # (seeds, reduced grid) -> specs
    report: Callable[[list[Row], Path], str]  # rows, output dir -> summary markdown


def mean_sd(values: Sequence[float]) -> MeanSd:
    vals = [float(v) for v in values]
    if not vals:
        return math.nan, math.nan
    return statistics.fmean(vals), statistics.stdev(vals) if len(vals) > 1 else 0.0


def fmt(values: Sequence[float], digits: int = 2) -> str:
    m, s = mean_sd(values)
    return f"{m:.{digits}f} ± {s:.{digits}f}" if len(values) > 1 else f"{m:.{digits}f}"


def group(rows: list[Row], *keys: str) -> dict[tuple[Any, ...], list[Row]]:
    out: dict[tuple[Any, ...], list[Row]] = defaultdict(list)
    for r in rows:
        out[tuple(r[k] for k in keys)].append(r)
    return dict(sorted(out.items(), key=lambda kv: tuple(str(k) for k in kv[0])))


def col(rows: list[Row], name: str) -> list[float]:
    return [float(r[name]) for r in rows]


def is_true(value: Any) -> bool:
    """A boolean column, from memory (bool) or from a CSV ("True")."""
    return value is True or str(value) == "True"


def count_true(rows: list[Row], name: str) -> int:
    return sum(is_true(r[name]) for r in rows)


def all_true(rows: list[Row], name: str) -> bool:
    return count_true(rows, name) == len(rows)


def any_true(rows: list[Row], name: str) -> bool:
    return count_true(rows, name) > 0


def seeds_of(seeds: int) -> range:
    return range(max(1, seeds))


DELAY_METRICS = (
    ("err_max_cm", "max distance error (cm)", "max_error"),
    ("err_mean_cm", "mean distance error (cm)", "mean_error"),
    ("time_s", "total time (s)", "total_time"),
)
"""(column, axis label, plot file stem) of the metrics plotted against delay."""


def delay_metric_series(
    by: dict[tuple[Any, ...], list[Row]], delays: list[float], variants: dict[str, str]
) -> list[tuple[str, str, Series]]:
    """(file stem, axis label, a line per variant) for each of ``DELAY_METRICS``; rows
    are grouped by (variant, delay), whose keys are strings when they come from a CSV."""
    out = []
    for metric, ylabel, name in DELAY_METRICS:
        series: Series = {}
        for variant, label in variants.items():
            stats = [
                mean_sd(col(by.get((variant, d), by.get((variant, str(d)), [])), metric))
                for d in delays
            ]
            series[label] = ([s[0] for s in stats], [s[1] for s in stats])
        out.append((name, ylabel, series))
    return out
