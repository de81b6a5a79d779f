"""``cost`` (paper II.B): the controller's work per cycle, HPF against fast marching."""

from __future__ import annotations

from pathlib import Path

from camera_sim.scenes import STILL_SCENES
from experiments.catalog.common import Experiment, Row, group
from experiments.plots import cost_plot
from experiments.runner import RunSpec


def cost_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    names = ["mixed-shapes", "corridor"] if reduced else [n for n in STILL_SCENES if n != "barrier"]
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
    hpf_us: list[float] = []
    fm_us: list[float] = []
    ns: list[float] = []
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
    if ns:
        cost_plot(out / "cost.png", ns, hpf_us, fm_us)
    notes = [
        "- Paper (II.B): FM costs N checks per cycle, HPF delta-L additions: HPF is cheaper by "
        "N / delta-L, more so the longer the path.",
        "- Ours: the work counts follow that claim exactly (columns 3-5). Measured time per "
        "cycle tells a smaller story: each HPF step is a compiled bilinear look-up and safety "
        "check, each FM check one vectorised distance, so at these N (a few hundred to a few "
        "thousand) both cost microseconds next to the frame's localization.",
    ]
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n\n![cost](cost.png)\n"


EXPERIMENT = Experiment("cost", "II.B", "real-time work per control cycle", cost_specs, cost_report)
