"""Plots of simulated runs (matplotlib, off-screen)."""

from __future__ import annotations

from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt
import numpy as np

from camera_sim.camera import render
from camera_sim.scenes import Scene
from experiments.harness import RunResult


def plot_run(scene: Scene, result: RunResult, out: Path, title: str | None = None) -> None:
    """The workspace, the ideal path (white) and the actual path (red), like Fig. 10."""
    w_m, h_m = scene.geometry.size_m
    image = render(scene, noise_sigma=0.0)[..., ::-1]  # BGR -> RGB
    fig, (ax, ax_err) = plt.subplots(
        1, 2, figsize=(12, 4.6), gridspec_kw={"width_ratios": [1.5, 1]}
    )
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
    fig.tight_layout()
    fig.savefig(out, dpi=110)
    plt.close(fig)
