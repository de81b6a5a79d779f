"""Real delay on the real links: netem proxies between the processes."""

import statistics
import time

import pytest

from server.control.gsm import GainSchedule
from tests.integration.system import System, wait_until

pytestmark = pytest.mark.integration


@pytest.fixture
def system(tmp_path):
    s = System(tmp_path)
    try:
        yield s
    finally:
        s.close()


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
