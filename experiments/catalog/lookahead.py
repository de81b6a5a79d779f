"""``lookahead`` (paper Fig. 6, 7): a fixed delta-L of 1 to 8 steps at ~0 delay."""

from __future__ import annotations

from pathlib import Path

from experiments.catalog.common import (
    MAIN_SCENE,
    NEAR_ZERO_DELAY,
    Experiment,
    Row,
    col,
    count_true,
    fmt,
    group,
    mean_sd,
    seeds_of,
)
from experiments.plots import lookahead_plot
from experiments.runner import RunSpec


def lookahead_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    steps = (1, 8) if reduced else tuple(range(1, 9))
    return [
        RunSpec("lookahead", MAIN_SCENE, delay_s=NEAR_ZERO_DELAY, lookahead=f"fixed:{n}", seed=s,
                max_time_s=300.0)
        for n in steps for s in seeds_of(seeds)
    ]  # fmt: skip


def lookahead_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "delta_l")
    keys = sorted(by, key=lambda k: int(k[0]))
    xs = [int(k[0]) for k in keys]
    times = [mean_sd(col(by[k], "time_s")) for k in keys]
    errs = [mean_sd(col(by[k], "err_mean_cm")) for k in keys]
    maxs = [mean_sd(col(by[k], "err_max_cm")) for k in keys]
    lookahead_plot(out / "lookahead.png", xs, times, errs)
    lines = [
        "| delta-L | total time (s) | mean error (cm) | max error (cm) | arrived |",
        "|---:|---:|---:|---:|---:|",
    ]
    for k in keys:
        r = by[k]
        lines.append(
            f"| {k[0]} | {fmt(col(r, 'time_s'), 1)} | {fmt(col(r, 'err_mean_cm'))} | "
            f"{fmt(col(r, 'err_max_cm'))} | {count_true(r, 'arrived')}"
            f"/{len(r)} |"
        )
    t_first, t_last = times[0][0], times[-1][0]
    falls = t_last < t_first
    grows = errs[-1][0] > errs[0][0]
    notes = [
        "- Paper (Fig. 6-7): 27 s at delta-L 1 and 16 s at delta-L 8; error grows with delta-L.",
        f"- Ours: {t_first:.1f} s at delta-L {xs[0]} and {t_last:.1f} s at delta-L {xs[-1]}: "
        f"time {'falls' if falls else 'does not fall'} with delta-L; mean error "
        f"{'grows' if grows else 'does not grow'} ({errs[0][0]:.2f} to {errs[-1][0]:.2f} cm, "
        f"max {maxs[0][0]:.2f} to {maxs[-1][0]:.2f} cm).",
        "- Why our times spread wider: we take the paper at its word that v and omega are "
        "proportional to d0 (alpha = gain * d0), so delta-L 1 drives at an eighth of the "
        "speed of delta-L 8. The paper's 27 s vs 16 s implies a speed that saturates; its "
        "speed law is not given.",
    ]
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![lookahead](lookahead.png)\n"


EXPERIMENT = Experiment(
    "lookahead",
    "Fig. 6, 7",
    "fixed delta-L 1-8 at ~0 delay",
    lookahead_specs,
    lookahead_report,
)
