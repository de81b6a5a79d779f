"""``hpf-vs-fm`` (paper Fig. 12, 13): the HPF planner against fast marching over delay."""

from __future__ import annotations

from pathlib import Path

from experiments.catalog.common import (
    MAIN_SCENE,
    Experiment,
    Row,
    col,
    count_true,
    delay_metric_series,
    fmt,
    group,
    mean_sd,
    seeds_of,
)
from experiments.plots import delay_metric_plots
from experiments.runner import RunSpec

COMPARE_DELAYS = (0.1, 0.3, 0.6, 0.9, 1.2)


def compare_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    delays = (0.1, 1.2) if reduced else COMPARE_DELAYS
    # The earlier iSpace took its reference a set distance along the path: the 0.4 m
    # look-ahead, fixed. The curvature-aware eq. (8) belongs to the HPF system.
    return [
        RunSpec(
            "hpf-vs-fm",
            MAIN_SCENE,
            planner=p,
            delay_s=d,
            seed=s,
            lookahead="dynamic" if p == "hpf" else "fixed:8",
        )
        for p in ("hpf", "fm")
        for d in delays
        for s in seeds_of(seeds)
    ]


def compare_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "planner", "delay_s")
    delays = sorted({float(r["delay_s"]) for r in rows})
    metrics = delay_metric_series(by, delays, {"hpf": "HPF", "fm": "FM"})
    delay_metric_plots(out, delays, metrics, "HPF against fast marching")
    lines = [
        "| delay (s) | planner | max error (cm) | mean error (cm) | time (s) | "
        "min clearance (cm) | arrived |",
        "|---:|---|---:|---:|---:|---:|---:|",
    ]
    wins = {"err_max_cm": 0, "err_mean_cm": 0, "time_s": 0, "min_clearance_cm": 0}
    for d in delays:
        cells = {}
        for planner in ("hpf", "fm"):
            r = by.get((planner, d), by.get((planner, str(d)), []))
            cells[planner] = r
            lines.append(
                f"| {d} | {planner.upper()} | {fmt(col(r, 'err_max_cm'))} | "
                f"{fmt(col(r, 'err_mean_cm'))} | {fmt(col(r, 'time_s'), 1)} | "
                f"{fmt(col(r, 'min_clearance_cm'), 1)} | "
                f"{count_true(r, 'arrived')}/{len(r)} |"
            )
        for metric in wins:
            h, f = mean_sd(col(cells["hpf"], metric))[0], mean_sd(col(cells["fm"], metric))[0]
            better = h > f if metric == "min_clearance_cm" else h < f
            wins[metric] += int(better)
    n = len(delays)
    notes = [
        "- Paper (Fig. 12-13): HPF beats fast marching on max error, mean error and total "
        "time at every delay.",
        f"- Ours: HPF is better on max error at {wins['err_max_cm']}/{n} delays, on mean error "
        f"at {wins['err_mean_cm']}/{n}, on total time at {wins['time_s']}/{n}, and keeps more "
        f"clearance at {wins['min_clearance_cm']}/{n}.",
        "- FM tracks its path with a set look-ahead of 0.4 m (the earlier iSpace had no eq. 8); "
        "HPF uses eq. (8). Both are scored against their own ideal path.",
        "- Where fast marching wins here, our best reading: its path is the shortest one, "
        "straight between obstacle corners, so the quadratic controller (which slows on "
        "curvature) drives it faster, and the tracker pulls the UGV back onto it, while HPF "
        "guidance from a displaced position follows a neighbouring streamline and never "
        "returns to the ideal one. The paper's FM system also localized by template "
        "matching. The price of FM is clearance: its path grazes the configuration-space "
        "boundary, the HPF path keeps to the middle of free space (the Dirichlet setting).",
    ]
    images = "![max](max_error.png) ![mean](mean_error.png) ![time](total_time.png)"
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n" + images + "\n"


EXPERIMENT = Experiment(
    "hpf-vs-fm", "Fig. 12, 13", "HPF against fast marching", compare_specs, compare_report
)
