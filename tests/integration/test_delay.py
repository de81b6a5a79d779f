"""Real delay on the real links: netem proxies between the processes."""

import statistics
import time

import pytest

from experiments.launcher import completed_run, wait_for
from experiments.rig import System
from experiments.scoring import Clearance
from server.control.gsm import GainSchedule

pytestmark = pytest.mark.integration
UGV_RADIUS_M = 0.10
CAMERA_CLOCK_AHEAD_S = 30.0  # the camera's clock is not the server's


def start_delayed(system: System, loop_delay_s: float, jitter_s: float = 0.0):
    """Server, UGV and camera with a netem proxy on both links, each carrying half the
    loop delay in both directions (as ``ispace demo --delay`` does); the control URLs."""
    system.start_server()
    camera_ws, camera_ctl = system.start_proxy("netem-camera", loop_delay_s / 2, jitter_s / 2)
    ugv_ws, ugv_ctl = system.start_proxy("netem-ugv", loop_delay_s / 2, jitter_s / 2)
    system.start_ugv(server=ugv_ws)
    system.start_camera(server=camera_ws, clock_offset_s=CAMERA_CLOCK_AHEAD_S)
    system.wait_seen()
    assert system.upload().status_code == 200
    return camera_ctl, ugv_ctl


@pytest.mark.parametrize(
    "loop_delay_s",
    # 0.6 s is the fast tier's delayed run over real processes; the whole suite has all three.
    [pytest.param(0.1, marks=pytest.mark.slow), 0.6, pytest.param(1.2, marks=pytest.mark.slow)],
)
def test_goal_reached_without_collision_under_injected_delay(system, loop_delay_s):
    start_delayed(system, loop_delay_s, jitter_s=0.05 * loop_delay_s)
    run_id = system.set_goal()["run_id"]
    wait_for(
        lambda: system.status()["state"] not in ("planning", "navigating"),
        150,
        "the run to end",
        interval=0.5,
    )
    status = system.status()
    assert status["state"] == "arrived", status
    run = completed_run(system.http, run_id, headers=system.auth)
    assert run["end_state"] == "arrived"
    samples = run["samples"]
    truth = [(s["true_x"], s["true_y"]) for s in samples if s["true_x"] is not None]
    assert len(truth) > 0.8 * len(samples) > 50
    clearance = Clearance(system.scene, UGV_RADIUS_M)
    assert min(clearance(x, y) for x, y in truth) > 0, "the UGV touched an obstacle"
    # The round trip of the UGV link is half the loop delay each way: the whole delay.
    rtt = statistics.median(s["rtt_s"] for s in samples if s["rtt_s"] is not None)
    assert rtt == pytest.approx(loop_delay_s, rel=0.1)
    # The camera's clock runs 30 s ahead; the NTP-style estimate takes it out, so the
    # measured camera latency is the injected half of the loop delay (plus encoding).
    latency = statistics.median(
        s["camera_latency_s"] for s in samples if s["camera_latency_s"] is not None
    )
    assert latency == pytest.approx(loop_delay_s / 2, rel=0.1, abs=0.01)
    # No two-way exchange can see a difference between the two directions' delays, and
    # there is one here: the camera's frames keep its direction busy, so its jitter
    # turns into head-of-line blocking, while the sync requests have the other to
    # themselves. In a seeded model of this link (15 fps, 1000 seeds) the worst error
    # was 33 ms at 1.2 s (30 ms jitter a direction) and 15 ms at 0.6 s.
    offset = system.metric("ispace_camera_clock_offset_seconds")
    leg_jitter_s = 0.05 * loop_delay_s / 2
    assert offset == pytest.approx(CAMERA_CLOCK_AHEAD_S, abs=0.02 + leg_jitter_s)


@pytest.mark.slow
def test_commands_older_than_the_ugvs_limit_are_refused_for_as_long_as_the_delay_lasts(
    system,
):
    """The hostile review: the UGV took minus the smallest of its last 64 delays as the
    server's clock, so under +1.5 s it refused 63 commands, then from 5.9 s drove on
    1.55 s-old ones. Now the age is a bound on the server's clock (NTP over the
    commands and their acknowledgements), and "refused" never slides back."""
    system.start_server()
    ugv_ws, ugv_ctl = system.start_proxy("netem-ugv", 0.05)
    system.start_ugv(server=ugv_ws, max_age_s="1.0")
    system.start_camera()
    system.wait_seen()
    assert system.upload().status_code == 200
    system.set_goal()
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.05, 30, "the UGV to move")
    assert system.status()["commands_rejected"] == 0

    def server_to_ugv(delay_s):
        # The UGV is the proxy's client: server-to-UGV bytes go upstream-to-client.
        body = {"upstream_to_client": {"delay": {"delay_s": delay_s}}}
        assert system.http.post(ugv_ctl, json=body).status_code == 200

    server_to_ugv(1.55)  # +1.5 s, all of it on the command link, raised mid-run
    wait_for(lambda: system.status()["state"] == "link_too_slow", 15, "the server to say why")
    status = system.status()
    assert "ISPACE_UGV_MAX_AGE_S" in status["error"] and status["command_age_s"] >= 1.5
    wait_for(lambda: abs(system.truth()["linear_x"]) < 0.005, 5, "the UGV to stop")
    # Watch for 8 s, past the 5.9 s at which the old filter slid back to executing.
    rejected = system.status()["commands_rejected"]
    t0 = time.monotonic()
    while time.monotonic() - t0 < 8.0:
        truth = system.truth()
        assert abs(truth["linear_x"]) < 0.005 and abs(truth["angular_z"]) < 0.01
        assert system.status()["state"] == "link_too_slow"
        time.sleep(0.25)
    assert system.status()["commands_rejected"] > rejected + 8 * 15 * 0.7
    server_to_ugv(0.05)
    wait_for(lambda: system.status()["state"] == "navigating", 20, "the run to go on")
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.05, 20, "the UGV to go on")


@pytest.mark.slow
def test_injected_delay_is_measured_and_the_gain_follows_it(system):
    """GSM alone, whose gain is scheduled on the delay. (With prediction, the default,
    the gain follows the prediction's trust instead, and stays high at this delay.)"""
    system.start_server(predict="false")
    camera_ws, camera_ctl = system.start_proxy("netem-camera", 0.2, 0.01)
    ugv_ws, ugv_ctl = system.start_proxy("netem-ugv", 0.2, 0.01)
    system.start_ugv(server=ugv_ws)
    system.start_camera(server=camera_ws)
    system.wait_seen()
    system.upload()
    r = system.http.post("/api/ugvs/ugv1/goal", json={"x": 3.7, "y": 2.0}, headers=system.auth)
    assert r.status_code == 202

    def rtts(n=15):
        values = []
        while len(values) < n:
            rtt = system.status()["rtt_s"]
            if rtt is not None:
                values.append(rtt)
            time.sleep(0.1)
        return values

    # 0.2 s each way on the UGV link: the round trip is 0.4 s, within 10 %.
    wait_for(lambda: system.status()["rtt_s"] is not None, 20, "a round trip")
    assert statistics.median(rtts()) == pytest.approx(0.4, rel=0.1)
    low_gain = system.status()["gain"]
    # Raise every link to 0.5 s each way mid-run, without reconnecting.
    for url in (camera_ctl, ugv_ctl):
        body = {
            "client_to_upstream": {"delay": {"delay_s": 0.5, "jitter_s": 0.01}},
            "upstream_to_client": {"delay": {"delay_s": 0.5, "jitter_s": 0.01}},
        }
        assert system.http.post(url, json=body).status_code == 200
    t0 = time.monotonic()
    table = GainSchedule.packaged()
    wait_for(lambda: system.status()["gain"] <= table.gain(1.0) + 0.05, 5, "the gain to drop")
    # Within 2.5 s of the change: the first acknowledgement over the slower link comes
    # back after its 1 s round trip, and the estimate follows within a few more (15 a
    # second). The time is the network's, which a busy CPU does not stretch; the margin
    # over the ~1.3 s it takes is for the test's own polling of the status.
    assert time.monotonic() - t0 < 2.5
    assert system.status()["gain"] < low_gain
    assert statistics.median(rtts()) == pytest.approx(1.0, rel=0.1)
    assert system.status()["state"] in ("navigating", "arrived")


@pytest.mark.slow
def test_delay_spike_stops_the_ugv_safely_and_it_recovers(system):
    # GSM alone: with prediction the gain rightly stays high through a 2 s spike.
    system.start_server(predict="false")
    camera_ws, camera_ctl = system.start_proxy("netem-camera", 0.05)
    ugv_ws, ugv_ctl = system.start_proxy("netem-ugv", 0.05)
    system.start_ugv(server=ugv_ws)
    system.start_camera(server=camera_ws)
    system.wait_seen()
    system.upload()
    assert (
        system.http.post(
            "/api/ugvs/ugv1/goal", json={"x": 3.7, "y": 2.0}, headers=system.auth
        ).status_code
        == 202
    )
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.05, 30, "the UGV to move")
    clearance = Clearance(system.scene, 0.10)
    before = []
    for _ in range(10):
        before.append(abs(system.truth()["linear_x"]))
        time.sleep(0.1)

    def set_delay(each_way):
        body = {"delay": {"delay_s": each_way}}
        for url in (camera_ctl, ugv_ctl):
            patch = {"client_to_upstream": body, "upstream_to_client": body}
            assert system.http.post(url, json=patch).status_code == 200

    set_delay(0.5)  # a 2 s loop-delay spike
    t0 = time.monotonic()
    speeds, margins = [], []
    while time.monotonic() - t0 < 4.0:
        t = system.truth()
        speeds.append(abs(t["linear_x"]))
        margins.append(clearance(t["x"], t["y"]))
        time.sleep(0.1)
    # The GSM sees the longer delay and scales the commands down: the UGV crawls (or,
    # were commands a full second late, the UGV would refuse them as stale and stop);
    # it never touches an obstacle.
    assert statistics.median(speeds[-10:]) < 0.5 * statistics.median(before)
    assert min(margins) > 0
    set_delay(0.05)
    wait_for(lambda: abs(system.truth()["linear_x"]) > 0.05, 20, "the UGV to recover")
