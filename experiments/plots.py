"""Every plot the experiments and ``ispace simulate --plot`` write, as PNG files.

The callers compute; these functions only draw what they are given. matplotlib is
imported inside them, so importing this module (or the catalog) costs nothing until a
plot is made. Figures are built with ``matplotlib.figure.Figure`` and saved through
its Agg canvas, without pyplot: no backend is chosen, no global figure list grows,
and a caller's own pyplot backend is left as it was.
"""

from __future__ import annotations

import io
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

import numpy as np

from camera_sim.camera import render

if TYPE_CHECKING:
    from matplotlib.figure import Figure

    from camera_sim.scenes import Scene
    from experiments.run_types import RunResult

MeanSd = tuple[float, float]
Series = dict[str, tuple[list[float], list[float]]]
"""Label -> (means, standard deviations), one point per x."""
DPI = 110


def _figure(width_in: float, height_in: float) -> Figure:
    from matplotlib.figure import Figure

    return Figure(figsize=(width_in, height_in))


def _save(fig: Figure, path: Path) -> None:
    """Draw ``fig`` to ``path`` (its format from the suffix, PNG without one). Drawn in
    memory and written here: savefig to a file says nothing of a failed write (to
    ``/dev/full`` it returned as if written), and this raises its OSError."""
    fig.tight_layout()
    buffer = io.BytesIO()
    fig.savefig(buffer, dpi=DPI, format=path.suffix.lstrip(".").lower() or "png")
    path.write_bytes(buffer.getvalue())


def plot_run(scene: Scene, result: RunResult, out: Path, title: str | None = None) -> None:
    """The workspace, the ideal path (white) and the actual path (red), like Fig. 10."""
    w_m, h_m = scene.geometry.size_m
    image = render(scene, noise_sigma=0.0)[..., ::-1]  # BGR -> RGB
    fig = _figure(12, 4.6)
    ax, ax_err = fig.subplots(1, 2, gridspec_kw={"width_ratios": [1.5, 1]})
    ax.imshow(image, extent=(0, w_m, 0, h_m), origin="upper")
    ref = result.reference_path
    if len(ref):
        ax.plot(ref[:, 0], ref[:, 1], color="white", lw=2.0, label="ideal path (delta-L = 1)")
    traj = result.trajectory
    ax.plot(traj[:, 0], traj[:, 1], color="red", lw=1.5, label="actual path")
    sx, sy, _ = scene.start
    ax.plot([sx], [sy], "o", color="deepskyblue", label="start")
    gx, gy = scene.goal_xy
    ax.plot([gx], [gy], "o", color="red", mec="white", label="goal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_xlim(0, w_m)
    ax.set_ylim(0, h_m)
    ax.legend(loc="upper left", fontsize=8, framealpha=0.8)
    ax.set_title(title or f"{scene.name}: {result.final_state}, {result.time_s:.1f} s")
    times = np.array([s.t for s in result.samples if s.distance_error_m is not None])
    errors = np.array(
        [100 * s.distance_error_m for s in result.samples if s.distance_error_m is not None]
    )
    if len(times):
        ax_err.plot(times, errors, color="red", lw=1.0)
    ax_err.set_xlabel("time (s)")
    ax_err.set_ylabel("distance error (cm)")
    stats = result.distance_error_cm
    ax_err.set_title(
        f"distance error: mean {stats['mean']:.2f}, median {stats['median']:.2f}, "
        f"max {stats['max']:.2f} cm"
    )
    ax_err.grid(alpha=0.3)
    _save(fig, out)


def errorbar_plot(
    path: Path,
    xs: Sequence[float],
    series: Series,
    xlabel: str,
    ylabel: str,
    title: str,
) -> None:
    """A line with error bars per series against ``xs``."""
    fig = _figure(6.4, 4.2)
    ax = fig.subplots()
    for label, (means, sds) in series.items():
        ax.errorbar(xs, means, yerr=sds, marker="o", capsize=3, label=label)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def delay_metric_plots(
    out: Path, delays: Sequence[float], metrics: list[tuple[str, str, Series]], title: str
) -> None:
    """``out/STEM.png`` per (stem, axis label, series) against the added loop delay."""
    for name, ylabel, series in metrics:
        errorbar_plot(
            out / f"{name}.png",
            delays,
            series,
            "total added loop delay (s)",
            ylabel,
            f"{title}: {ylabel}",
        )


def lookahead_plot(
    path: Path, steps: Sequence[int], times: Sequence[MeanSd], errors: Sequence[MeanSd]
) -> None:
    """Total time (with the paper's two points) and mean error against a fixed delta-L."""
    fig = _figure(6.4, 4.2)
    ax1 = fig.subplots()
    ax1.errorbar(
        steps,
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
        steps,
        [e[0] for e in errors],
        yerr=[e[1] for e in errors],
        marker="^",
        color="C3",
        capsize=3,
        label="mean distance error",
    )
    ax2.set_ylabel("mean distance error (cm)")
    fig.legend(loc="upper center", fontsize=8)
    ax1.grid(alpha=0.3)
    _save(fig, path)


def tradeoff_plot(path: Path, points: Sequence[tuple[str, MeanSd, MeanSd]]) -> None:
    """(look-ahead mode, total time, mean error) as points; ``dynamic`` stands out."""
    fig = _figure(6.4, 4.2)
    ax = fig.subplots()
    for mode, t, e in points:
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
    ax.set_xlabel("total time (s)")
    ax.set_ylabel("mean distance error (cm)")
    ax.set_title("time against accuracy: fixed delta-L and eq. (8)")
    ax.grid(alpha=0.3)
    ax.legend(fontsize=8)
    _save(fig, path)


def turnaround_plot(
    path: Path,
    scene: Scene,
    result: RunResult,
    start: tuple[float, float, float],
    reverse_steps: int,
) -> None:
    """The run on the workspace with heading arrows, and a close-up of the turn."""
    poses = np.array([s.true_pose for s in result.samples])
    fig = _figure(12, 4.6)
    ax, axz = fig.subplots(1, 2)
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
    x0, y0, _ = start
    axz.set_xlim(x0 - 0.35, x0 + 0.45)
    axz.set_ylim(y0 - 0.35, y0 + 0.35)
    axz.set_title(f"the turn-around: {reverse_steps} control steps in reverse")
    _save(fig, path)


def cost_plot(
    path: Path, ns: Sequence[float], hpf_us: Sequence[float], fm_us: Sequence[float]
) -> None:
    """Controller time per cycle against the fast-marching path length N."""
    order = np.argsort(ns)
    fig = _figure(6.4, 4.2)
    ax = fig.subplots()
    ax.plot(np.array(ns)[order], np.array(hpf_us)[order], "o-", label="HPF (delta-L additions)")
    ax.plot(np.array(ns)[order], np.array(fm_us)[order], "s-", label="FM (N nearest-point checks)")
    ax.set_xlabel("fast-marching path length N (points)")
    ax.set_ylabel("controller time per cycle (us)")
    ax.grid(alpha=0.3)
    ax.legend()
    _save(fig, path)


def delay_curve_plot(
    path: Path,
    rtts: Sequence[float],
    panels: Sequence[tuple[str, Series, Series]],
) -> None:
    """The collapse curve: completion (%) over max error (cm) against the round trip,
    one column per link case (title, completion series, max-error series), a line per
    arm."""
    fig = _figure(4.2 * len(panels), 6.4)
    axes = fig.subplots(2, len(panels), squeeze=False, sharex=True)
    for k, (title, completion, error) in enumerate(panels):
        top, bottom = axes[0][k], axes[1][k]
        for label, (means, _) in completion.items():
            top.plot(rtts, means, marker="o", label=label)
        for label, (means, sds) in error.items():
            bottom.errorbar(rtts, means, yerr=sds, marker="o", capsize=3, label=label)
        top.set_title(title)
        top.set_ylim(-5, 105)
        top.set_ylabel("completion (%)" if k == 0 else "")
        bottom.set_ylabel("max distance error (cm)" if k == 0 else "")
        bottom.set_xlabel("round trip (s)")
        for ax in (top, bottom):
            ax.grid(alpha=0.3)
    axes[0][0].legend(fontsize=8)
    _save(fig, path)
