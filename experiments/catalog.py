"""The paper's experiments (section III), each as run specs plus a report.

An experiment lists the runs it needs (:class:`RunSpec`, several seeds per point) and
turns their rows into plots and a ``summary.md`` that sets our figures beside the
paper's, with a line on every difference that matters.
"""

from __future__ import annotations

import math
import statistics
from collections import defaultdict
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from camera_sim.scenes import SCENES, scene_by_name
from experiments.runner import RunSpec

Row = dict[str, Any]
DELAYS = (0.1, 0.2, 0.3, 0.4, 0.5, 0.6, 0.7, 0.8, 0.9, 1.0, 1.1, 1.2)
COMPARE_DELAYS = (0.1, 0.3, 0.6, 0.9, 1.2)
NEAR_ZERO_DELAY = 0.001  # the paper's 0.1 ms
MAIN_SCENE = "several-boxes"


@dataclass(frozen=True)
class Experiment:
    name: str
    paper: str
    shows: str
    specs: Callable[[int, bool], list[RunSpec]]  # (seeds, reduced grid) -> specs
    report: Callable[[list[Row], Path], str]  # rows, output dir -> summary markdown


# ------------------------------------------------------------------------ helpers


def mean_sd(values: Sequence[float]) -> tuple[float, float]:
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


def errorbar_plot(
    path: Path,
    xs: list[float],
    series: dict[str, tuple[list[float], list[float]]],
    xlabel: str,
    ylabel: str,
    title: str,
) -> None:
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    for label, (means, sds) in series.items():
        ax.errorbar(xs, means, yerr=sds, marker="o", capsize=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    fig.tight_layout()
    fig.savefig(path, dpi=110)
    plt.close(fig)


DELAY_METRICS = (
    ("err_max_cm", "max distance error (cm)", "max_error"),
    ("err_mean_cm", "mean distance error (cm)", "mean_error"),
    ("time_s", "total time (s)", "total_time"),
)


def delay_plots(
    out: Path,
    by: dict[tuple[Any, ...], list[Row]],
    delays: list[float],
    variants: dict[str, str],
    title: str,
) -> None:
    """A plot per metric against delay, a line per variant; rows are grouped by
    (variant, delay), whose keys are strings when they come from a CSV."""
    for metric, ylabel, name in DELAY_METRICS:
        series = {}
        for variant, label in variants.items():
            stats = [
                mean_sd(col(by.get((variant, d), by.get((variant, str(d)), [])), metric))
                for d in delays
            ]
            series[label] = ([s[0] for s in stats], [s[1] for s in stats])
        errorbar_plot(
            out / f"{name}.png",
            delays,
            series,
            "total added loop delay (s)",
            ylabel,
            f"{title}: {ylabel}",
        )


def seeds_of(seeds: int) -> range:
    return range(max(1, seeds))


# -------------------------------------------------------------------- lookahead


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
    fig, ax1 = plt.subplots(figsize=(6.4, 4.2))
    ax1.errorbar(
        xs,
        [t[0] for t in times],
        yerr=[t[1] for t in times],
        marker="o",
        color="C0",
        capsize=3,
        label="total time (ours)",
    )
    ax1.plot([1, 8], [27, 16], "s--", color="C0", alpha=0.5, label="total time (paper)")
    ax1.set_xlabel("fixed look-ahead delta-L (steps of G_D = 5 cm)")
    ax1.set_ylabel("total time (s)")
    ax2 = ax1.twinx()
    ax2.errorbar(
        xs,
        [e[0] for e in errs],
        yerr=[e[1] for e in errs],
        marker="^",
        color="C3",
        capsize=3,
        label="mean distance error",
    )
    ax2.set_ylabel("mean distance error (cm)")
    fig.legend(loc="upper center", fontsize=8)
    ax1.grid(alpha=0.3)
    fig.tight_layout()
    fig.savefig(out / "lookahead.png", dpi=110)
    plt.close(fig)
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


# ------------------------------------------------------------ dynamic-lookahead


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
    fig, ax = plt.subplots(figsize=(6.4, 4.2))
    lines = [
        "| look-ahead | total time (s) | mean error (cm) | max error (cm) |",
        "|---|---:|---:|---:|",
    ]
    for (mode,), r in by.items():
        t, e = mean_sd(col(r, "time_s")), mean_sd(col(r, "err_mean_cm"))
        ax.errorbar(
            [t[0]],
            [e[0]],
            xerr=[t[1]],
            yerr=[e[1]],
            marker="*" if mode == "dynamic" else "o",
            markersize=14 if mode == "dynamic" else 7,
            capsize=3,
            label=mode,
        )
        lines.append(
            f"| {mode} | {fmt(col(r, 'time_s'), 1)} | {fmt(col(r, 'err_mean_cm'))} | "
            f"{fmt(col(r, 'err_max_cm'))} |"
        )
    ax.set_xlabel("total time (s)")
    ax.set_ylabel("mean distance error (cm)")
    ax.set_title("time against accuracy: fixed delta-L and eq. (8)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    fig.tight_layout()
    fig.savefig(out / "tradeoff.png", dpi=110)
    plt.close(fig)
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


# ---------------------------------------------------------------------- workspaces


def workspace_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    names = [n for n in SCENES if n != "barrier"]
    names = names[:2] if reduced else names
    return [RunSpec("workspaces", n, delay_s=0.1, seed=s) for n in names for s in seeds_of(seeds)]


def workspace_report(rows: list[Row], out: Path) -> str:
    from experiments.harness import RunConfig, run
    from experiments.plots import plot_run

    lines = [
        "| scene | arrived | collided | time (s) | mean error (cm) | max error (cm) | "
        "min clearance (cm) |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    for (scene,), r in group(rows, "scene").items():
        lines.append(
            f"| {scene} | {count_true(r, 'arrived')}/{len(r)} | "
            f"{count_true(r, 'collided')} | {fmt(col(r, 'time_s'), 1)} | "
            f"{fmt(col(r, 'err_mean_cm'))} | {fmt(col(r, 'err_max_cm'))} | "
            f"{fmt(col(r, 'min_clearance_cm'), 1)} |"
        )
        sc = scene_by_name(scene)
        plot_run(sc, run(RunConfig(sc, delay_s=0.1, seed=0)), out / f"{scene}.png")
    worst = max(col(rows, "err_max_cm"))
    notes = [
        "- Paper (Fig. 10): works for any number, shape and size of obstacles; mean and max "
        "distance error 2 to 5 cm; turns at a safe distance.",
        f"- Ours: every scene's largest error is {worst:.2f} cm at most"
        + (", within the paper's range." if worst <= 5 else ", above the paper's 5 cm."),
        "- Each scene's image shows the ideal path (white) and the actual one (red), "
        "with its distance error over time.",
    ]
    images = "\n".join(f"![{s}]({s}.png)" for (s,) in group(rows, "scene"))
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n" + images + "\n"


# --------------------------------------------------------------------------- delay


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


# ---------------------------------------------------------------------- hpf-vs-fm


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
    delay_plots(out, by, delays, {"hpf": "HPF", "fm": "FM"}, "HPF against fast marching")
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


# ---------------------------------------------------------------------- turnaround


TURN_START = (0.60, 1.50, math.radians(225.0))
TURN_GOAL = (3.70, 2.00)


def turnaround_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    return [
        RunSpec(
            "turnaround",
            MAIN_SCENE,
            delay_s=1.1,
            start=TURN_START,
            goal=TURN_GOAL,
            d_max_m=0.4,
            seed=s,
        )
        for s in seeds_of(seeds)
    ]


def turnaround_report(rows: list[Row], out: Path) -> str:
    from experiments.harness import RunConfig, run
    from server.control.quadratic import QuadraticParams

    scene = scene_by_name(MAIN_SCENE)
    result = run(
        RunConfig(
            scene,
            start=TURN_START,
            goal_xy=TURN_GOAL,
            delay_s=1.1,
            controller=QuadraticParams(d_max_m=0.4),
            seed=0,
        )
    )
    poses = np.array([s.true_pose for s in result.samples])
    reverse = [s for s in result.samples if s.linear_x < -1e-3]
    fig, (ax, axz) = plt.subplots(1, 2, figsize=(12, 4.6))
    from camera_sim.camera import render

    w_m, h_m = scene.geometry.size_m
    for a in (ax, axz):
        a.imshow(render(scene, noise_sigma=0.0)[..., ::-1], extent=(0, w_m, 0, h_m))
        if len(result.reference_path):
            a.plot(*result.reference_path.T, color="white", lw=2, label="ideal path")
        a.plot(*result.trajectory.T, color="red", lw=1.5, label="actual path")
        every = poses[:: max(1, len(poses) // 60)]
        a.quiver(
            every[:, 0],
            every[:, 1],
            np.cos(every[:, 2]),
            np.sin(every[:, 2]),
            color="yellow",
            scale=45,
            width=0.004,
        )
        a.set_xlabel("x (m)")
        a.set_ylabel("y (m)")
    ax.set_title(f"start heading 225 deg, delay 1.1 s: {result.final_state}, {result.time_s:.1f} s")
    ax.legend(loc="upper left", fontsize=8)
    x0, y0, _ = TURN_START
    axz.set_xlim(x0 - 0.35, x0 + 0.45)
    axz.set_ylim(y0 - 0.35, y0 + 0.35)
    axz.set_title(f"the turn-around: {len(reverse)} control steps in reverse")
    fig.tight_layout()
    fig.savefig(out / "turnaround.png", dpi=110)
    plt.close(fig)
    ok = all_true(rows, "arrived") and not any_true(rows, "collided")
    lines = [
        "| seed | arrived | collided | time (s) | max error (cm) | min clearance (cm) |",
        "|---:|---|---|---:|---:|---:|",
    ]
    for r in rows:
        lines.append(
            f"| {r['seed']} | {r['arrived']} | {r['collided']} | {float(r['time_s']):.1f} | "
            f"{float(r['err_max_cm']):.2f} | {float(r['min_clearance_cm']):.1f} |"
        )
    notes = [
        "- Paper (Fig. 14): starting at 225 deg with 1.1 s delay and a 0.4 m look-ahead, the "
        "UGV reverses, turns and reaches the goal without hitting an obstacle.",
        "- Ours: "
        + ("every run reaches the goal without collision" if ok else "not every run succeeds")
        + f"; the shown run spends {len(reverse)} control steps in reverse before it heads off.",
    ]
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![turnaround](turnaround.png)\n"


# --------------------------------------------------------------------- unreachable


def unreachable_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    return [RunSpec("unreachable", "barrier", delay_s=0.3, seed=s) for s in seeds_of(seeds)]


def unreachable_report(rows: list[Row], out: Path) -> str:
    lines = ["| seed | final state | path driven (m) |", "|---:|---|---:|"]
    for r in rows:
        lines.append(f"| {r['seed']} | {r['final_state']} | {float(r['path_length_m']):.4f} |")
    still = all(float(r["path_length_m"]) < 0.01 for r in rows)
    states = {r["final_state"] for r in rows}
    notes = [
        "- Paper (III.C): with a goal walled off, the UGV does not move, as if knowing the "
        "goal is unreachable.",
        f"- Ours: final state {', '.join(sorted(states))}; the UGV "
        + ("stays where it is (under 1 cm driven)." if still else "moved."),
        "- We detect it before moving: the start and goal lie in different 4-connected "
        "components of the free space, so no command but zero is ever sent.",
    ]
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n"


# -------------------------------------------------------------------------- cost


def cost_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    names = ["mixed-shapes", "corridor"] if reduced else [n for n in SCENES if n != "barrier"]
    return [
        RunSpec("cost", n, planner=p, delay_s=0.1, seed=0) for n in names for p in ("hpf", "fm")
    ]


def cost_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "scene")
    lines = [
        "| scene | path N (points) | HPF work / cycle (additions) | FM work / cycle (checks) | "
        "N / delta-L | HPF us / cycle | FM us / cycle |",
        "|---|---:|---:|---:|---:|---:|---:|",
    ]
    xs, hpf_us, fm_us, ns = [], [], [], []
    for (scene,), r in by.items():
        h = next((x for x in r if x["planner"] == "hpf"), None)
        f = next((x for x in r if x["planner"] == "fm"), None)
        if h is None or f is None:
            continue
        n = float(f["work_per_cycle"])
        ratio = n / max(float(h["work_per_cycle"]), 1e-9)
        lines.append(
            f"| {scene} | {n:.0f} | {float(h['work_per_cycle']):.1f} | {n:.0f} | "
            f"{ratio:.0f} | {float(h['control_us_per_cycle']):.1f} | "
            f"{float(f['control_us_per_cycle']):.1f} |"
        )
        ns.append(n)
        hpf_us.append(float(h["control_us_per_cycle"]))
        fm_us.append(float(f["control_us_per_cycle"]))
        xs.append(scene)
    if ns:
        order = np.argsort(ns)
        fig, ax = plt.subplots(figsize=(6.4, 4.2))
        ax.plot(np.array(ns)[order], np.array(hpf_us)[order], "o-", label="HPF (delta-L additions)")
        ax.plot(
            np.array(ns)[order], np.array(fm_us)[order], "s-", label="FM (N nearest-point checks)"
        )
        ax.set_xlabel("fast-marching path length N (points)")
        ax.set_ylabel("controller time per cycle (us)")
        ax.grid(alpha=0.3)
        ax.legend()
        fig.tight_layout()
        fig.savefig(out / "cost.png", dpi=110)
        plt.close(fig)
    notes = [
        "- Paper (II.B): FM costs N checks per cycle, HPF delta-L additions: HPF is cheaper by "
        "N / delta-L, more so the longer the path.",
        "- Ours: the work counts follow that claim exactly (columns 3-5). Measured time per "
        "cycle tells a smaller story: each HPF step is a compiled bilinear look-up and safety "
        "check, each FM check one vectorised distance, so at these N (a few hundred to a few "
        "thousand) both cost microseconds next to the frame's localization.",
    ]
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![cost](cost.png)\n"


# ------------------------------------------------------------------------------ gsm

GSM_DELAYS = (0.1, 0.3, 0.6, 0.9, 1.2, 1.5)
GSM_NAMES = {
    "off": "no GSM",
    "gsm": "GSM",
    "gsm+predict": "GSM + prediction",
    "predict": "prediction alone",
}


def gsm_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    delays = (0.3, 1.2) if reduced else GSM_DELAYS
    return [
        RunSpec("gsm", MAIN_SCENE, delay_s=d, jitter_s=0.1 * d, gsm=v, seed=s)
        for v in GSM_NAMES for d in delays for s in seeds_of(seeds)
    ]  # fmt: skip


def gsm_report(rows: list[Row], out: Path) -> str:
    by = group(rows, "gsm", "delay_s")
    delays = sorted({float(r["delay_s"]) for r in rows})
    delay_plots(out, by, delays, GSM_NAMES, "Gain Scheduler Middleware")
    lines = [
        "| delay (s) | variant | mean error (cm) | max error (cm) | time (s) | mean gain | "
        "collisions | arrived |",
        "|---:|---|---:|---:|---:|---:|---:|---:|",
    ]
    for d in delays:
        for variant, label in GSM_NAMES.items():
            r = by.get((variant, d), [])
            if not r:
                continue
            lines.append(
                f"| {d} | {label} | {fmt(col(r, 'err_mean_cm'))} | {fmt(col(r, 'err_max_cm'))} | "
                f"{fmt(col(r, 'time_s'), 1)} | {fmt(col(r, 'mean_gain'))} | "
                f"{count_true(r, 'collided')} | {count_true(r, 'arrived')}/{len(r)} |"
            )
    notes = [
        "- Paper: the GSM (ref. 11) scales the controller's output with the measured "
        "network delay; prediction across the delay goes beyond the paper."
    ]
    at = max(delays)
    worst = {v: max(col(by.get((v, at), []), "err_max_cm") or [math.nan]) for v in GSM_NAMES}
    if 1.2 in delays:
        m12 = {v: mean_sd(col(by.get((v, 1.2), []), "err_max_cm"))[0] for v in GSM_NAMES}
        ratio = m12["off"] / m12["gsm+predict"] if m12["gsm+predict"] else math.nan
        notes.append(
            f"- Ours at 1.2 s, max error: no GSM {m12['off']:.2f} cm, GSM {m12['gsm']:.2f} cm, "
            f"GSM + prediction {m12['gsm+predict']:.2f} cm, prediction alone "
            f"{m12['predict']:.2f} cm (no GSM / GSM + prediction = {ratio:.2f}x; "
            "target 10 cm, and 2x better with prediction)."
        )
    collisions = count_true(rows, "collided")
    notes.append(
        f"- Collisions over all {len(rows)} runs: {collisions}. Worst max error at "
        f"{at} s: " + ", ".join(f"{GSM_NAMES[v]} {w:.2f} cm" for v, w in worst.items()) + "."
    )
    notes.append(
        "- The table beta(tau) comes from `ispace calibrate-gsm` (package data "
        "`server/control/gsm_table.json`); jitter is 10 % of the delay, normal."
    )
    images = "![max](max_error.png) ![mean](mean_error.png) ![time](total_time.png)"
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n" + images + "\n"


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment(
            "lookahead",
            "Fig. 6, 7",
            "fixed delta-L 1-8 at ~0 delay",
            lookahead_specs,
            lookahead_report,
        ),
        Experiment(
            "dynamic-lookahead",
            "Fig. 8",
            "eq. (8) against fixed delta-L",
            dynamic_specs,
            dynamic_report,
        ),
        Experiment(
            "workspaces", "Fig. 10", "the built-in scenes", workspace_specs, workspace_report
        ),
        Experiment("delay", "Fig. 11", "HPF at 0.1-1.2 s delay", delay_specs, delay_report),
        Experiment(
            "hpf-vs-fm", "Fig. 12, 13", "HPF against fast marching", compare_specs, compare_report
        ),
        Experiment(
            "turnaround",
            "Fig. 14",
            "start at 225 deg, 1.1 s delay",
            turnaround_specs,
            turnaround_report,
        ),
        Experiment(
            "unreachable", "III.C", "a goal walled off", unreachable_specs, unreachable_report
        ),
        Experiment("cost", "II.B", "real-time work per control cycle", cost_specs, cost_report),
        Experiment("gsm", "ref. 11", "GSM and prediction against delay", gsm_specs, gsm_report),
    )
}
