"""``dynamic-lookahead`` (paper Fig. 8): eq. (8) against fixed delta-L values."""

from __future__ import annotations

from pathlib import Path

from experiments.catalog.common import (
    MAIN_SCENE,
    NEAR_ZERO_DELAY,
    Experiment,
    Row,
    col,
    fmt,
    group,
    mean_sd,
    seeds_of,
)
from experiments.plots import tradeoff_plot
from experiments.runner import RunSpec


def dynamic_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    modes = (
        ("dynamic", "fixed:8")
        if reduced
        else ("dynamic", "fixed:1", "fixed:2", "fixed:4", "fixed:6", "fixed:8")
    )
    return [
        RunSpec("dynamic-lookahead", MAIN_SCENE, delay_s=NEAR_ZERO_DELAY, lookahead=m, seed=s,
                max_time_s=300.0)
        for m in modes for s in seeds_of(seeds)
    ]  # fmt: skip


def dynamic_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "lookahead")
    lines = [
        "| look-ahead | total time (s) | mean error (cm) | max error (cm) |",
        "|---|---:|---:|---:|",
    ]
    points = []
    for (mode,), r in by.items():
        points.append((mode, mean_sd(col(r, "time_s")), mean_sd(col(r, "err_mean_cm"))))
        lines.append(
            f"| {mode} | {fmt(col(r, 'time_s'), 1)} | {fmt(col(r, 'err_mean_cm'))} | "
            f"{fmt(col(r, 'err_max_cm'))} |"
        )
    tradeoff_plot(out / "tradeoff.png", points)
    dyn = by.get(("dynamic",), [])
    fixed = {k[0]: v for k, v in by.items() if k[0] != "dynamic"}
    dominated = [
        m
        for m, r in fixed.items()
        if mean_sd(col(r, "time_s"))[0] <= mean_sd(col(dyn, "time_s"))[0]
        and mean_sd(col(r, "err_mean_cm"))[0] <= mean_sd(col(dyn, "err_mean_cm"))[0]
    ]
    notes = [
        "- Paper (Fig. 8): the dynamic look-ahead balances path accuracy against total time.",
        "- Ours: "
        + (
            "no fixed delta-L is both faster and more accurate than eq. (8)."
            if not dominated
            else f"{', '.join(dominated)} is both faster and more accurate than eq. (8) here."
        ),
    ]
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![tradeoff](tradeoff.png)\n"


EXPERIMENT = Experiment(
    "dynamic-lookahead",
    "Fig. 8",
    "eq. (8) against fixed delta-L",
    dynamic_specs,
    dynamic_report,
)
