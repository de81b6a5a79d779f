"""Hostile and failing peers against the real processes: a peer that never reads, a
server and a camera killed mid-run, and a run a crash left open."""

from __future__ import annotations

import json
import sqlite3
import time

import pytest
from websockets.sync.client import connect

from experiments.launcher import completed_run, wait_for
from experiments.rig import StalledPeer, System

pytestmark = [pytest.mark.integration, pytest.mark.slow]
STOPPED_MPS = 0.005


# Control steps a second with the stalled peers attached, over the frames a second the
# server took before they came: 1 (or a little less: a step is a frame acted on) if
# they cost nothing. Measured in the same run, so that a busy machine, which slows
# both alike, cannot fail it; 0.7 leaves room for the camera's own unevenness (measured
# 0.99 quiet and 1.01 under two CPU burners, 2026-12-18). Before the fix the loop froze
# after ~10 s: the ratio fell towards 0 and the UGV was lost.
STALLED_RATIO = 0.7
BASELINE_S = 3.0


def test_a_stalled_peer_costs_the_fleet_nothing(system: System) -> None:
    """The hostile review: a peer on /ws/ugv/stall that never reads froze every UGV's
    commands after ~10 s (the frame loop awaited its send), and ugv1 went ugv_lost."""
    system.start_all()
    assert system.upload().status_code == 200
    before = system.metric("ispace_frames_total")
    t0 = time.monotonic()
    time.sleep(BASELINE_S)
    frames_per_s = (system.metric("ispace_frames_total") - before) / (time.monotonic() - t0)
    peers = [
        # With a marker: a second UGV on ugv1's disc marking would be refused at once.
        StalledPeer(f"{system.ws}/ws/ugv/stall?marker=3", system.token, rate=180.0),
        StalledPeer(f"{system.ws}/ws/telemetry", system.token, rate=0.0),
    ]
    try:
        run_id = system.set_goal()["run_id"]
        wait_for(lambda: system.status()["state"] == "arrived", 90, "the arrival", interval=0.2)
        metrics = completed_run(system.http, run_id, headers=system.auth)["metrics"]
        # The run is longer than the ~10 s after which the loop froze, peers attached.
        assert metrics["duration_s"] > 10.0
        steps_per_s = metrics["samples"] / metrics["duration_s"]
        assert steps_per_s > STALLED_RATIO * frames_per_s, (steps_per_s, frames_per_s)
        # Neither was let to hold anything for long: the one posing as a UGV
        # acknowledged no command, the dashboard's socket filled with frames.
        for peer, reason in (("ugv", "no_ack"), ("telemetry", "too_slow")):
            name = f'ispace_peers_closed_total{{peer="{peer}",reason="{reason}"}}'
            wait_for(lambda n=name: system.metric(n) >= 1, 30, f"the {peer} close")
        assert system.status()["state"] == "arrived"
    finally:
        for p in peers:
            p.close()


# When the speed is read after a kill: the bound on the time to stand (stop_s < 0.6).
# Braking alone from 0.2 m/s takes ~0.45 s (the 0.1 s motor lag with the 1 m/s^2 cap),
# so at 0.5 s the speed was once 5.01 mm/s against the 5 mm/s bound: a margin of
# milliseconds. Read at the bound itself, the two assertions say the same thing.
STOP_BOUND_S = 0.6


def speed_after(system: System, kill: str, after_s: float = STOP_BOUND_S) -> tuple[float, float]:
    """Kill ``kill`` mid-run; (how long the UGV took to stand still, its speed
    ``after_s`` after the kill), both from the UGV's own pose stream."""
    with connect(f"ws://127.0.0.1:{system.truth_port}", open_timeout=2, proxy=None) as truth:
        system.kill(kill)
        t_kill = time.time()  # after the process is gone: if anything, shortens the wait
        stop_s, speed = None, None
        while True:
            pose = json.loads(truth.recv(timeout=2))
            moving = abs(pose["linear_x"]) >= STOPPED_MPS or abs(pose["angular_z"]) >= 0.01
            if stop_s is None and not moving:
                stop_s = pose["t"] - t_kill
            if speed is None and pose["t"] >= t_kill + after_s:
                speed = abs(pose["linear_x"])
            if stop_s is not None and speed is not None:
                return stop_s, speed
            assert pose["t"] < t_kill + 5.0, "the UGV did not stop"


def test_server_killed_mid_run_stops_the_ugv_the_run_ends_interrupted_and_it_reconnects(system):
    system.start_all()
    system.upload()
    run_id = system.set_goal()["run_id"]
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.1, 30, "the UGV to move")
    time.sleep(1.0)  # under way, with samples stored
    stop_s, speed = speed_after(system, "server")
    # Before: still at 0.17-0.20 m/s 0.5 s after the kill, still ~0.95 s to stand
    # (the watchdog's 0.5 s, then braking). Now the closed link stops it at once: braking
    # alone, the 0.1 s motor lag with the 1 m/s^2 cap, ~0.45 s from 0.2 m/s to 5 mm/s.
    assert speed < STOPPED_MPS and stop_s < STOP_BOUND_S
    # What the dead server had stored is on disk: the run and its samples.
    with sqlite3.connect(system.db) as db:
        (count,) = db.execute("SELECT COUNT(*) FROM samples WHERE run_id = ?", (run_id,)).fetchone()
        runs = db.execute("SELECT COUNT(*) FROM runs WHERE run_id = ?", (run_id,)).fetchone()
    assert count > 10 and runs == (1,)
    system.start_server()
    run = system.http.get(f"/api/runs/{run_id}", headers=system.auth).json()
    assert run["end_state"] == "interrupted" and run["ended_at"] is not None
    assert run["metrics"]["samples"] > 10 and run["metrics"]["driven_m"] > 0.1
    # The UGV and the camera find the new server by themselves; a new goal drives it.
    system.wait_seen()
    assert system.upload().status_code == 200
    system.set_goal()
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.05, 30, "the UGV to move again")


def test_camera_killed_mid_run_stops_the_ugv_at_once_and_a_new_camera_resumes_it(system):
    system.start_all()
    system.upload()
    system.set_goal()
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.1, 30, "the UGV to move")
    stop_s, speed = speed_after(system, "camera")
    # Before: ~1 s to a standstill (the frame timeout, then the watchdog).
    assert speed < STOPPED_MPS and stop_s < STOP_BOUND_S
    assert system.status()["state"] == "ugv_lost"
    # A new camera numbers its frames from 1 again: the run goes on all the same.
    system.start_camera()
    wait_for(lambda: system.status()["state"] == "navigating", 10, "the run to go on")
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.05, 10, "the UGV to move again")
