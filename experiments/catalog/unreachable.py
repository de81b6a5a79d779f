"""``unreachable`` (paper III.C): a goal walled off; the UGV should not move."""

from __future__ import annotations

from pathlib import Path

from experiments.catalog.common import Experiment, Row, seeds_of
from experiments.runner import RunSpec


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


EXPERIMENT = Experiment(
    "unreachable", "III.C", "a goal walled off", unreachable_specs, unreachable_report
)
