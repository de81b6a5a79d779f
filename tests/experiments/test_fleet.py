"""A fleet in the virtual-time harness: the deployed fleet glue, several UGVs at once."""

from __future__ import annotations

import json
import subprocess
import sys
from dataclasses import replace
from pathlib import Path

import pytest

from camera_sim.scenes import builtin_scenario, scene_from_scenario
from experiments.fleet_harness import markers_of, run_fleet
from experiments.harness import RunConfig
from server.control.gsm import GsmOptions
from shared.scenario import parse_scenario

REPO = Path(__file__).resolve().parents[2]
SERVER_GSM = GsmOptions(schedule=True, predict=True)

CROSSING = {
    "name": "two-cross",
    "pixels": [640, 480],
    "obstacles": [{"disc": [0.6, 0.6, 0.15]}],
    "ugvs": [
        {"id": "ugv1", "start": [1.2, 1.5, 0], "goal": [2.8, 1.5]},
        {"id": "ugv2", "start": [2.0, 0.7, 90], "goal": [2.0, 2.3]},
    ],
}


def test_markers_default_to_the_place_in_the_list():
    spec = builtin_scenario("fleet-swap")
    assert markers_of(spec) == [0, 1, 2, 3]
    single = builtin_scenario("several-boxes")
    assert markers_of(single) == [None]  # one UGV: the paper's disc marking
    given = parse_scenario(
        {**CROSSING, "ugvs": [{**CROSSING["ugvs"][0], "marker": 7}, CROSSING["ugvs"][1]]}
    )
    assert markers_of(given) == [7, 1]


def test_head_on_in_a_corridor_the_lower_priority_yields_and_both_arrive():
    """Two UGVs swap ends of a corridor too narrow for both: without the rule they
    would stand nose to nose forever (each is the other's obstacle)."""
    spec = builtin_scenario("fleet-corridor")
    base = RunConfig(scene=scene_from_scenario(spec), delay_s=0.1, gsm=SERVER_GSM, max_time_s=60)
    result = run_fleet(spec, base)
    assert result.ugv_collisions == 0
    assert not result.collided
    assert result.arrived, {k: (r.final_state, r.error) for k, r in result.ugvs.items()}
    first, second = result.ugvs["ugv1"], result.ugvs["ugv2"]
    # ugv1 has the priority: it never yields; ugv2 gets out of its way, then follows.
    assert result.yielding_s["ugv1"] == 0.0
    assert result.yielding_s["ugv2"] > 1.0
    assert first.time_s < second.time_s
    assert first.min_clearance_cm >= 0 and second.min_clearance_cm >= 0


def test_a_higher_priority_ugv_waiting_at_a_corridor_has_its_way_reserved():
    """ugv2 starts inside the corridor, so ugv1 finds its way cut at once and waits
    (blocked) outside, where ugv2 could drive round it. Without the reservation ugv2
    went first, and ugv1 waited until ugv2 had arrived; with it ugv2 backs out."""
    spec = builtin_scenario("fleet-corridor")
    inside = spec.ugvs[1].model_copy(update={"start": (2.3, 1.5, 180.0)})
    spec = spec.model_copy(update={"ugvs": [spec.ugvs[0], inside]})
    # Cut short: by then ugv1 is under way through the corridor and ugv2 still waits.
    base = RunConfig(scene=scene_from_scenario(spec), delay_s=0.1, gsm=SERVER_GSM, max_time_s=20)
    result = run_fleet(spec, base)
    assert result.ugv_collisions == 0 and not result.collided
    assert result.yielding_s["ugv1"] == 0.0 and result.yielding_s["ugv2"] > 10.0
    first, second = result.ugvs["ugv1"], result.ugvs["ugv2"]
    assert first.final_state == "navigating" and second.final_state == "yielding"


def test_the_guard_keeps_a_fleet_apart_while_its_re_solves_lag():
    """Four UGVs swap corners, each re-solve landing 1.5 s late (a loaded machine):
    their plans are then made before they see each other coming. Without the guard
    they drive into each other; with it no two touch."""
    spec = builtin_scenario("fleet-swap")
    base = RunConfig(
        scene=scene_from_scenario(spec), delay_s=0.1, gsm=SERVER_GSM, max_time_s=25,
        world_lag_s=1.5,
    )  # fmt: skip
    unguarded = run_fleet(spec, replace(base, peer_guard=False))
    assert unguarded.ugv_collisions > 0
    guarded = run_fleet(spec, base)
    assert guarded.ugv_collisions == 0 and not guarded.collided


@pytest.mark.parametrize("fmt", ["json"])
def test_simulate_prints_each_ugv_and_the_fleet_keys(tmp_path, fmt):
    path = tmp_path / "cross.json"
    path.write_text(json.dumps(CROSSING))
    out = subprocess.run(
        [sys.executable, "-m", "ispace_cli", "simulate", "--scenario", str(path), "--json"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr
    summary = json.loads(out.stdout)
    assert set(summary["ugvs"]) == {"ugv1", "ugv2"}
    for s in summary["ugvs"].values():
        # every single-UGV key, per UGV
        for key in ("arrived", "collided", "time_s", "distance_error_cm", "final_state"):
            assert key in s
    assert summary["arrived"] is True
    assert summary["collided"] is False
    assert summary["ugv_collisions"] == 0
