"""A fleet in the virtual-time harness: the deployed fleet glue, several UGVs at once."""

from __future__ import annotations

import json
from dataclasses import replace

import pytest

import ispace_cli
from camera_sim.scenes import builtin_scenario, scene_from_scenario
from experiments.harness import run_fleet
from experiments.run_types import RunConfig, markers_of
from server.control.gsm import GsmOptions
from shared.scenario import parse_scenario
from tests.documented import documented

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


@pytest.mark.slow
def test_head_on_in_a_corridor_the_lower_priority_yields_and_both_arrive(capsys):
    """Two UGVs swap ends of a corridor too narrow for both: without the rule they
    would stand nose to nose forever (each is the other's obstacle). Run as the docs
    show it (``ispace simulate --scene fleet-corridor --json``, in process): the
    server's GSM, 0.1 s of delay, seed 0."""
    assert ispace_cli.main(documented("ispace simulate --scene fleet-corridor --json")) == 0
    result = json.loads(capsys.readouterr().out)
    ugvs = result["ugvs"]
    assert result["ugv_collisions"] == 0
    assert result["collided"] is False
    assert result["arrived"] is True, {k: (u["final_state"], u["error"]) for k, u in ugvs.items()}
    first, second = ugvs["ugv1"], ugvs["ugv2"]
    # ugv1 has the priority: it never yields; ugv2 gets out of its way, then follows.
    assert first["yielding_s"] == 0.0
    assert second["yielding_s"] > 1.0
    assert first["time_s"] < second["time_s"]
    assert first["min_clearance_cm"] >= 0 and second["min_clearance_cm"] >= 0


@pytest.mark.slow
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


@pytest.mark.slow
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


def test_simulate_prints_each_ugv_and_the_fleet_keys(tmp_path, capsys):
    """The keys a tool reads from ``ispace simulate --scenario FILE --json`` for a
    fleet: every single-UGV key per UGV, and the fleet's own. A few simulated seconds
    are enough for the keys (the corridor test above checks a whole run's figures)."""
    path = tmp_path / "cross.json"
    path.write_text(json.dumps(CROSSING))
    argv = ["simulate", "--scenario", str(path), "--json", "--max-time", "3"]
    assert ispace_cli.main(argv) == 0
    summary = json.loads(capsys.readouterr().out)
    assert set(summary["ugvs"]) == {"ugv1", "ugv2"}
    for s in summary["ugvs"].values():
        # every single-UGV key, per UGV
        for key in ("arrived", "collided", "time_s", "distance_error_cm", "final_state"):
            assert key in s
        assert s["time_s"] == pytest.approx(3.0, abs=0.1) and s["path_length_m"] > 0.05
    for key in ("arrived", "collided", "ugv_collisions", "time_s", "wall_s"):
        assert key in summary
    assert summary["collided"] is False
    assert summary["ugv_collisions"] == 0
