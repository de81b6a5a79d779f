"""Real delay on the real links: netem proxies between the processes."""

import statistics
import time

import pytest

from server.control.gsm import GainSchedule
from tests.integration.system import wait_until

pytestmark = pytest.mark.integration


def test_injected_delay_is_measured_and_the_gain_follows_it(system):
    system.start_server()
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
    wait_until(lambda: system.status()["rtt_s"] is not None, 20, "a round trip")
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
    wait_until(lambda: system.status()["gain"] <= table.gain(1.0) + 0.05, 5, "the gain to drop")
    assert time.monotonic() - t0 < 2.5
    assert system.status()["gain"] < low_gain
    assert statistics.median(rtts()) == pytest.approx(1.0, rel=0.1)
    assert system.status()["state"] in ("navigating", "arrived")


def test_delay_spike_stops_the_ugv_safely_and_it_recovers(system):
    from experiments.harness import Clearance

    system.start_server()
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
    wait_until(lambda: abs(system.truth()["linear_x"]) > 0.05, 30, "the UGV to move")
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
    wait_until(lambda: abs(system.truth()["linear_x"]) > 0.05, 20, "the UGV to recover")
