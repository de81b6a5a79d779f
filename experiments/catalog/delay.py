"""``delay`` (paper Fig. 11): HPF's distance error at 0.1 to 1.2 s of added loop delay."""

from __future__ import annotations

from pathlib import Path

from experiments.catalog.common import (
    MAIN_SCENE,
    Experiment,
    Row,
    col,
    count_true,
    fmt,
    group,
    mean_sd,
    seeds_of,
)
from experiments.plots import errorbar_plot
from experiments.runner import RunSpec

DELAYS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)


def delay_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    delays = (0.3, 1.2) if reduced else DELAYS
    return [
        RunSpec("delay", MAIN_SCENE, delay_s=d, seed=s) for d in delays for s in seeds_of(seeds)
    ]


def delay_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "delay_s")
    keys = sorted(by, key=lambda k: float(k[0]))
    xs = [float(k[0]) for k in keys]
    series = {
        name: ([mean_sd(col(by[k], c))[0] for k in keys], [mean_sd(col(by[k], c))[1] for k in keys])
        for name, c in (("mean", "err_mean_cm"), ("median", "err_median_cm"), ("max", "err_max_cm"))
    }
    errorbar_plot(
        out / "delay.png",
        xs,
        series,
        "total added loop delay (s)",
        "distance error (cm)",
        "HPF: distance error against network delay (Fig. 11)",
    )
    lines = [
        "| delay (s) | mean (cm) | median (cm) | max (cm) | arrived | collided |",
        "|---:|---:|---:|---:|---:|---:|",
    ]
    for k in keys:
        r = by[k]
        lines.append(
            f"| {k[0]} | {fmt(col(r, 'err_mean_cm'))} | {fmt(col(r, 'err_median_cm'))} | "
            f"{fmt(col(r, 'err_max_cm'))} | "
            f"{count_true(r, 'arrived')}/{len(r)} | "
            f"{count_true(r, 'collided')} |"
        )
    at = {float(k[0]): by[k] for k in keys}
    notes = [
        "- Paper (Fig. 11): mean 1 cm and max < 5 cm at 0.3 s; max 20 cm at 1.2 s; error "
        "grows roughly exponentially with delay."
    ]
    if 0.3 in at:
        notes.append(
            f"- Ours at 0.3 s: mean {mean_sd(col(at[0.3], 'err_mean_cm'))[0]:.2f} cm, "
            f"max {max(col(at[0.3], 'err_max_cm')):.2f} cm."
        )
    if 1.2 in at:
        notes.append(
            f"- Ours at 1.2 s: max {max(col(at[1.2], 'err_max_cm')):.2f} cm. Smaller than "
            "the paper's because our controller's gain is set low enough to be stable "
            "at 1.2 s without gain scheduling, which costs time at small delays."
        )
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![delay](delay.png)\n"


EXPERIMENT = Experiment("delay", "Fig. 11", "HPF at 0.1-1.2 s delay", delay_specs, delay_report)
