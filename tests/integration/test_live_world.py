"""A live world through the real processes: a person crosses the UGV's way."""

import warnings

import pytest

from camera_sim.scenes import SCENARIO_DIR
from experiments.launcher import completed_run, wait_for
from experiments.rig import System
from experiments.scoring import Contacts

pytestmark = [pytest.mark.integration, pytest.mark.slow]

UGV_RADIUS_M = 0.10
# A person walks back and forth across the room's middle at 0.475 m/s: every 8 s they
# cross the UGV's straight way (y = 1.5 m), so they are about whenever it gets there.
PATROL = SCENARIO_DIR / "patrol.json"


@pytest.fixture
def live_system(tmp_path):
    s = System(tmp_path, scenario=PATROL)
    try:
        yield s
    finally:
        s.close()


def test_a_crossing_mover_is_seen_and_the_ugv_arrives_without_touching_it(live_system):
    system = live_system
    system.start_all()
    assert system.upload().status_code == 200  # the empty workspace: no UGV, no person
    run_id = system.set_goal()["run_id"]
    wait_for(lambda: system.status()["state"] == "arrived", 120, "arrival")
    live = system.status()["live"]
    assert live["replans"] > 0 and live["replan_ms"] is not None
    assert system.metric("ispace_replans_total") > 0
    run = completed_run(system.http, run_id, headers=system.auth)
    assert run["end_state"] == "arrived"
    # The person's true place at each sample's time (the camera's scenario clock and
    # the server's are this host's clock), against the UGV's true place; a contact is
    # judged as the harness judges it: the UGV's fault when, as it begins, the UGV moves
    # toward the person (its velocity from consecutive true places).
    contacts = Contacts(system.scene, UGV_RADIUS_M)
    gaps, last = [], None
    for s in run["samples"]:
        if s["true_x"] is None:
            continue
        vx = vy = 0.0
        if last is not None and s["t"] > last["t"]:
            dt = s["t"] - last["t"]
            vx, vy = (s["true_x"] - last["true_x"]) / dt, (s["true_y"] - last["true_y"]) / dt
        gaps.append(contacts.clearance(s["t"] - system.epoch, s["true_x"], s["true_y"], vx, vy))
        last = s
    assert len(gaps) > 50
    # A sample's truth is up to a command's flight (~ms here) off its time: at most a
    # centimetre of the person's walk.
    assert not contacts.collided, f"the UGV drove into the person ({min(gaps):.3f} m)"
    if contacts.struck:
        # The person walked into the UGV while it stood (blocked) in their way: the
        # movers do not react, and the UGV does not yet give way (seen on a loaded
        # machine, where the timing puts the UGV in the person's path).
        warnings.warn(f"the person walked into the standing UGV ({min(gaps):.3f} m)", stacklevel=1)
