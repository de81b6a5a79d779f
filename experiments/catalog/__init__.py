"""The paper's experiments (section III), one module each, as run specs plus a report.

An experiment lists the runs it needs (:class:`RunSpec`, several seeds per point) and
turns their rows into plots and a ``summary.md`` that sets our figures beside the
paper's, with a line on every difference that matters. The reports compute; the plots
they write are drawn by ``experiments.plots``.

``EXPERIMENTS`` keeps the order in which ``ispace experiment all`` runs and reports them.
"""

from __future__ import annotations

from experiments.catalog import (
    cost,
    delay,
    delay_curve,
    dynamic_lookahead,
    fleet,
    gsm,
    hpf_vs_fm,
    lookahead,
    moving,
    turnaround,
    unreachable,
    workspaces,
)
from experiments.catalog.common import (
    MAIN_SCENE,
    NEAR_ZERO_DELAY,
    Experiment,
    Row,
    fmt,
    is_true,
    mean_sd,
)
from experiments.catalog.delay import delay_report
from experiments.catalog.hpf_vs_fm import compare_report

EXPERIMENTS: dict[str, Experiment] = {
    module.EXPERIMENT.name: module.EXPERIMENT
    for module in (
        lookahead,
        dynamic_lookahead,
        workspaces,
        delay,
        hpf_vs_fm,
        turnaround,
        unreachable,
        cost,
        gsm,
        delay_curve,
        moving,
        fleet,
    )
}

__all__ = [
    "EXPERIMENTS",
    "MAIN_SCENE",
    "NEAR_ZERO_DELAY",
    "Experiment",
    "Row",
    "compare_report",
    "delay_report",
    "fmt",
    "is_true",
    "mean_sd",
]
