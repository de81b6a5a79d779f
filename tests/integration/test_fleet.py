"""Two UGV processes under one camera process, driven to their goals by one server."""

from __future__ import annotations

import bisect
import math

import pytest

from camera_sim.scenes import builtin_scenario, scene_from_scenario
from experiments.launcher import LocalSystem, completed_run, fleet_of, wait_for

pytestmark = pytest.mark.integration


@pytest.fixture
def fleet():
    spec = builtin_scenario("fleet-swap")
    spec = spec.model_copy(update={"ugvs": spec.ugvs[:2]})  # two UGVs swap a diagonal
    system = LocalSystem(scene_from_scenario(spec), prefix="ispace-fleet-", ugvs=fleet_of(spec))
    try:
        yield spec, system
    finally:
        system.stop()


def closest_approach(a: list[dict], b: list[dict]) -> float:
    """The least distance between two UGVs' true positions (from the acknowledgements),
    each sample of ``a`` against ``b``'s nearest in time."""
    b = sorted((s for s in b if s["true_x"] is not None), key=lambda s: s["t"])
    times = [s["t"] for s in b]
    least = math.inf
    for s in a:
        if s["true_x"] is None or not b:
            continue
        k = min(bisect.bisect_left(times, s["t"]), len(b) - 1)
        for o in b[max(0, k - 1) : k + 1]:
            least = min(least, math.hypot(s["true_x"] - o["true_x"], s["true_y"] - o["true_y"]))
    return least


def test_two_ugvs_under_one_camera_reach_their_goals(fleet):
    spec, system = fleet
    with system.client() as http:
        system.prepare(http)
        listed = http.get("/api/ugvs").json()["ugvs"]
        assert [u["id"] for u in listed] == ["ugv1", "ugv2"]  # by priority
        assert [u["marker"] for u in listed] == [0, 1]
        for u, entry in zip(listed, spec.ugvs, strict=True):
            # Each is seen by its own marker, where it stands.
            assert math.dist((u["pose"]["x"], u["pose"]["y"]), entry.start[:2]) < 0.03
        runs = {}
        for entry in spec.ugvs:
            r = http.post(
                f"/api/ugvs/{entry.id}/goal", json={"x": entry.goal[0], "y": entry.goal[1]}
            )
            assert r.status_code == 202, r.text
            runs[entry.id] = r.json()["run_id"]
        assert len(set(runs.values())) == 2  # a run each

        def all_ended():
            states = {u["id"]: u["state"] for u in http.get("/api/ugvs").json()["ugvs"]}
            return all(s in ("arrived", "unreachable", "idle") for s in states.values()) and states

        states = wait_for(all_ended, 120, "both UGVs to end their runs")
        assert states == {"ugv1": "arrived", "ugv2": "arrived"}
        done = {k: completed_run(http, v, timeout_s=10) for k, v in runs.items()}
        for ugv_id, run in done.items():
            assert run["end_state"] == "arrived"
            assert run["ugv_id"] == ugv_id
            last = [s for s in run["samples"] if s["true_x"] is not None][-1]
            goal = next(e.goal for e in spec.ugvs if e.id == ugv_id)
            assert math.dist((last["true_x"], last["true_y"]), goal) < 0.10
        # They crossed the room head-on along one diagonal, and never touched.
        assert closest_approach(done["ugv1"]["samples"], done["ugv2"]["samples"]) > 0.20
