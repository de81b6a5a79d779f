"""``fleet`` (beyond the paper, which drives one UGV): several UGVs under one camera.

Two scenes, each at 0.1 and 0.6 s of added loop delay:

* ``fleet-swap``: 4 UGVs swap the corners of a room with three obstacles (each drives
  the diagonal to the opposite corner, through the others' ways);
* ``fleet-corridor``: 2 UGVs swap the ends of a corridor too narrow for both, head-on.

Each UGV carries its own ArUco marker; the server finds them all in one pass over the
frame, treats each as an obstacle for the others (its disc swept along the command the
server last sent it), and resolves a meeting with the yielding rule (docs/fleet.md). As
the baseline, each UGV alone on the same start and goal, in the same scene.
"""

from __future__ import annotations

import copy
import json
from pathlib import Path
from typing import Any

from camera_sim.scenes import FLEET_DIR, builtin_scenario
from experiments.catalog.common import Experiment, Row, count_true, fmt, mean_sd, seeds_of
from experiments.plots import errorbar_plot
from experiments.runner import RunSpec

DELAYS = (0.1, 0.6)
SCENES = ("fleet-swap", "fleet-corridor")


def scenario(name: str) -> dict[str, Any]:
    """The built-in fleet scenario's file as parsed JSON (checked by the model first)."""
    builtin_scenario(name)
    loaded: dict[str, Any] = json.loads((FLEET_DIR / f"{name}.json").read_text())
    return loaded


def alone(spec: dict[str, Any], ugv_id: str) -> dict[str, Any]:
    """The scenario with only this UGV in it: the single UGV on the same path."""
    out = copy.deepcopy(spec)
    out["ugvs"] = [u for u in out["ugvs"] if u["id"] == ugv_id]
    out["name"] = f"{spec['name']}-{ugv_id}"
    return out


def fleet_specs(seeds: int, reduced: bool) -> list[RunSpec]:
    scenes = SCENES[1:] if reduced else SCENES
    delays = (0.1,) if reduced else DELAYS  # the quick check: the corridor's shortest
    specs = []
    for name in scenes:
        spec = scenario(name)
        for delay in delays:
            for seed in seeds_of(seeds):
                common: dict[str, Any] = {
                    "delay_s": delay,
                    "seed": seed,
                    "gsm": "gsm+predict",
                    "max_time_s": 120.0,
                }
                specs.append(
                    RunSpec(
                        "fleet", name, scenario=spec, extra={"case": name, "ugv": "fleet"}, **common
                    )
                )
                for u in spec["ugvs"]:
                    specs.append(
                        RunSpec(
                            "fleet",
                            name,
                            scenario=alone(spec, u["id"]),
                            extra={"case": name, "ugv": u["id"]},
                            **common,
                        )
                    )
    return specs


def fleet_report(rows: list[Row], out: Path) -> str:
    lines = [
        "| scene | delay (s) | UGVs | all arrived | UGV-UGV contacts | collisions | fleet time (s) "
        "| each UGV: fleet / alone (s) | yielded (s) |",
        "|---|---:|---:|---:|---:|---:|---:|---|---|",
    ]
    fleet_rows = [r for r in rows if r["ugv"] == "fleet"]
    contacts = collisions = arrived = 0
    for r in fleet_rows:
        case, delay, seed = r["case"], float(r["delay_s"]), r["seed"]
        ids = sorted(
            k[len("time_") :]
            for k in r
            if k.startswith("time_") and k != "time_s" and r[k] not in ("", None)
        )
        singles = {
            str(s["ugv"]): float(s["time_s"])
            for s in rows
            if s["case"] == case and float(s["delay_s"]) == delay and s["seed"] == seed
            and s["ugv"] != "fleet"
        }  # fmt: skip
        each = ", ".join(
            f"{k} {float(r['time_' + k]):.1f} / {singles.get(k, float('nan')):.1f}" for k in ids
        )
        yielded = ", ".join(f"{k} {float(r['yield_' + k]):.1f}" for k in ids)
        n_contacts = int(float(r["ugv_collisions"]))
        contacts += n_contacts
        collisions += int(str(r["collided"]) == "True")
        arrived += int(str(r["arrived"]) == "True")
        lines.append(
            f"| {case} | {delay} | {len(ids)} | {r['arrived']} | {n_contacts} | {r['collided']} "
            f"| {float(r['time_s']):.1f} | {each} | {yielded} |"
        )
    alone_rows = [r for r in rows if r["ugv"] != "fleet"]
    n = len(fleet_rows)
    notes = [
        "- Paper: none to compare with; it drives one UGV.",
        "- Ours: every UGV under one camera, each with its own marker, goal, run, GSM and "
        "link; each an obstacle for the others; meetings resolved by priority (yielding).",
        f"- Target: every UGV arrives, 0 UGV-UGV contacts, 0 collisions. Fleet runs: "
        f"{arrived}/{n} all arrived, {contacts} contacts, {collisions} with a collision"
        + (" (met)." if arrived == n and contacts == 0 and collisions == 0 else " (NOT met)."),
        f"- Baseline: each UGV alone on the same start and goal: "
        f"{count_true(alone_rows, 'arrived')}/{len(alone_rows)} arrived, mean time "
        f"{fmt([float(r['time_s']) for r in alone_rows], 1)} s.",
        *_ratios(fleet_rows, alone_rows),
        "- A fleet UGV's time counts from the goals being set together; one that yields "
        "waits for the higher-priority UGV to pass, so its time includes that wait.",
    ]
    _plot(rows, out)
    return "\n".join(lines) + "\n\n" + "\n".join(notes) + "\n"


def _ratios(fleet_rows: list[Row], alone_rows: list[Row]) -> list[str]:
    """Per scene and delay: the fleet's time (its last UGV) over the slowest UGV alone."""
    out = []
    for case, delay in sorted({(str(r["case"]), float(r["delay_s"])) for r in fleet_rows}):
        ratios = []
        for r in fleet_rows:
            if r["case"] != case or float(r["delay_s"]) != delay:
                continue
            alone = [
                float(a["time_s"])
                for a in alone_rows
                if a["case"] == case and float(a["delay_s"]) == delay and a["seed"] == r["seed"]
            ]
            if alone:
                ratios.append(float(r["time_s"]) / max(alone))
        if ratios:
            out.append(
                f"- {case} at {delay} s: the fleet takes {fmt(ratios, 2)} times as long as its "
                "slowest UGV alone."
            )
    return out


def _plot(rows: list[Row], out: Path) -> None:
    delays = sorted({float(r["delay_s"]) for r in rows})
    series: dict[str, tuple[list[float], list[float]]] = {}
    for case in sorted({str(r["case"]) for r in rows}):
        for tag, fleet in (("fleet", True), ("alone", False)):
            stats = [
                mean_sd(
                    [
                        float(r["time_s"])
                        for r in rows
                        if r["case"] == case
                        and float(r["delay_s"]) == d
                        and (r["ugv"] == "fleet") == fleet
                    ]
                )
                for d in delays
            ]
            series[f"{case} {tag}"] = ([m for m, _ in stats], [s for _, s in stats])
    errorbar_plot(
        out / "fleet_time.png",
        delays,
        series,
        "total added loop delay (s)",
        "time to goal (s): the fleet's last UGV, or one alone",
        "a fleet under one camera against each UGV alone",
    )


EXPERIMENT = Experiment(
    "fleet",
    "beyond the paper (one UGV)",
    "4 UGVs swapping corners and 2 head-on in a corridor, against each alone",
    fleet_specs,
    fleet_report,
)
