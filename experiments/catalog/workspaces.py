"""``workspaces`` (paper Fig. 10): every built-in scene but the walled-off one."""

from __future__ import annotations

from pathlib import Path

from camera_sim.scenes import STILL_SCENES, scene_by_name
from experiments.catalog.common import Experiment, Row, col, count_true, fmt, group, seeds_of
from experiments.harness import run
from experiments.plots import plot_run
from experiments.run_types import RunConfig
from experiments.runner import RunSpec


def workspace_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    names = [n for n in STILL_SCENES if n != "barrier"]
    names = names[:2] if reduced else names
    return [RunSpec("workspaces", n, delay_s=0.1, seed=s) for n in names for s in seeds_of(seeds)]


def workspace_report(rows: list[Row], out: Path) -> str:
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
        # The rows carry no trajectory: seed 0 is run again for the scene's picture.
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


EXPERIMENT = Experiment(
    "workspaces", "Fig. 10", "the built-in scenes", workspace_specs, workspace_report
)
