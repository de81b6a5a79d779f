"""The three real processes over real WebSockets and HTTP."""

import json
import math
import struct
import time
import zlib
from collections.abc import Iterator
from concurrent.futures import ThreadPoolExecutor

import pytest
from websockets.exceptions import ConnectionClosed
from websockets.sync.client import ClientConnection, connect

from experiments.launcher import completed_run, wait_for
from experiments.rig import System

pytestmark = pytest.mark.integration
WINDOW_S = 2.0  # how long the telemetry client reads
# The frame rate with a stalled telemetry client, over the rate while it read: 1 if the
# stall costs nothing. 0.7 leaves room for the camera's own unevenness on a busy machine
# (measured 0.99 quiet and 0.96 under two CPU burners, 2026-12-18).
STALLED_RATIO = 0.7


def read_until_closed(ws: ClientConnection) -> tuple[list[str | bytes], ConnectionClosed]:
    """Every message until the peer closes, and how it closed."""
    received: list[str | bytes] = []
    while True:
        try:
            received.append(ws.recv(timeout=10))
        except ConnectionClosed as closed:
            return received, closed


def moving(system, threshold=0.05):
    t = system.truth()
    return t is not None and abs(t["linear_x"]) > threshold


def stopped(system):
    t = system.truth()
    return t is not None and abs(t["linear_x"]) < 0.005 and abs(t["angular_z"]) < 0.01


@pytest.fixture(scope="module")
def shared_system(tmp_path_factory, numba_cache_warm) -> Iterator[System]:
    """One server, UGV and camera for the tests that need no fresh system."""
    s = System(tmp_path_factory.mktemp("networked"))
    try:
        s.start_all()
        yield s
    finally:
        s.close()


@pytest.fixture
def running(shared_system: System) -> Iterator[System]:
    """The module's system with the default workspace uploaded and no goal, before the
    test and after it, so that no test sees what another left."""

    def reset() -> None:
        assert shared_system.upload().status_code == 200
        r = shared_system.http.delete("/api/ugvs/ugv1/goal", headers=shared_system.auth)
        assert r.status_code in (200, 202, 204, 404), r.text
        wait_for(lambda: stopped(shared_system), 10, "the UGV to stand")

    reset()
    yield shared_system
    reset()


def test_upload_goal_arrive_and_estimate_matches_truth(running):
    system = running
    up = system.upload()
    assert up.status_code == 200 and 0.05 < up.json()["obstacle_fraction"] < 0.2
    r = system.http.post("/api/ugvs/ugv1/goal", json={"x": 0.9, "y": 0.28}, headers=system.auth)
    assert r.status_code == 202, r.text
    run_id = r.json()["run_id"]
    wait_for(lambda: system.status()["state"] == "arrived", 60, "arrival")
    run = completed_run(system.http, run_id, headers=system.auth)
    assert run["end_state"] == "arrived"
    samples = [s for s in run["samples"] if s["true_x"] is not None and s["est_x"] is not None]
    assert len(samples) > 20
    worst = max(math.hypot(s["est_x"] - s["true_x"], s["est_y"] - s["true_y"]) for s in samples)
    assert worst < 0.02
    csv_text = system.http.get(
        f"/api/runs/{run_id}", params={"format": "csv"}, headers=system.auth
    ).text
    assert (
        csv_text.startswith("run_id,t,seq")
        and len(csv_text.splitlines()) == len(run["samples"]) + 1
    )
    metrics = system.http.get("/metrics").text
    assert "ispace_frames_total" in metrics and "ispace_rtt_seconds" in metrics


def test_without_the_token_nothing_mutates_and_nothing_drives(running):
    system = running
    workspace = system.http.get("/api/workspace", headers=system.auth).json()
    # A UGV and a camera with a wrong token stop at once, with the reason: no retry
    # could get them in.
    wrong = dict(system.env, ISPACE_TOKEN="wrong-token")
    args = ("--server", system.ws)
    ugv = system.spawn(
        "intruder-ugv", "ugv", *args, "--id", "intruder", "--truth-port", "0", env=wrong
    )
    camera = system.spawn("intruder-camera", "camera", *args, env=wrong)
    assert ugv.wait(timeout=60) == 2 and camera.wait(timeout=60) == 2
    for name, peer in (("intruder-ugv", "ugv"), ("intruder-camera", "camera")):
        log = (system.tmp / f"{name}.log").read_text()
        assert f"ispace {peer}: error: the server at {system.ws}" in log, log
        assert "a valid token is required" in log and "Traceback" not in log
    assert (
        system.http.put(
            "/api/workspace", content=b"x", headers={"Content-Type": "image/png"}
        ).status_code
        == 401
    )
    bad = {"Authorization": "Bearer nope"}
    assert (
        system.http.post("/api/ugvs/ugv1/goal", json={"x": 1, "y": 1}, headers=bad).status_code
        == 401
    )
    assert system.http.delete("/api/ugvs/ugv1/goal").status_code == 401
    for path in ("/ws/camera", "/ws/ugv/ugv1"):
        with connect(system.ws + path, proxy=None) as ws, pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=5)
        assert info.value.rcvd.code == 4401  # the token: final, unlike a 1008
    assert system.http.get("/api/ugvs/ugv1").status_code == 401  # reads need it too
    assert system.http.get("/api/runs").status_code == 401
    # Nothing changed: the same workspace, no goal, the UGV standing; the intruder,
    # whose process has ended, was never let in.
    assert system.http.get("/api/workspace", headers=system.auth).json() == workspace
    assert system.status()["goal"] is None and stopped(system)
    never_got_in = system.http.get("/api/ugvs/intruder", headers=system.auth)
    assert never_got_in.status_code == 404


def test_bad_uploads_and_goals_get_reasons_and_keep_the_workspace(running):
    system = running
    assert system.upload().status_code == 200
    before = system.http.get("/api/workspace/edges.png", headers=system.auth).content
    a = system.auth
    png = {**a, "Content-Type": "image/png"}
    assert (
        system.http.put(
            "/api/workspace", content=b"\x89PNG\r\n\x1a\nbroken", headers=png
        ).status_code
        == 400
    )
    ihdr = struct.pack(">IIBBBBB", 100_000, 100_000, 8, 0, 0, 0, 0)
    bomb = (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", 13)
        + b"IHDR"
        + ihdr
        + struct.pack(">I", zlib.crc32(b"IHDR" + ihdr))
    )
    r = system.http.put("/api/workspace", content=bomb, headers=png)
    assert r.status_code == 400 and "100000x100000" in r.json()["detail"]
    assert (
        system.http.put(
            "/api/workspace", content=b"GIF89a", headers={**a, "Content-Type": "image/gif"}
        ).status_code
        == 415
    )
    big = system.http.put("/api/workspace", content=b"\0" * (9 * 1024 * 1024), headers=png)
    assert big.status_code == 413
    for bad_id in ("0", "9223372036854775808", "-9223372036854775809", "x"):
        assert system.http.get(f"/api/runs/{bad_id}", headers=a).status_code == 422
    assert system.http.get("/api/workspace/edges.png", headers=a).content == before
    goal = "/api/ugvs/ugv1/goal"
    off = system.http.post(goal, json={"x": 9.0, "y": 1.0}, headers=a)
    assert off.status_code == 422 and "off the" in off.json()["detail"]
    inside = system.http.post(goal, json={"x": 0.7, "y": 2.3}, headers=a)
    assert inside.status_code == 422 and "obstacle" in inside.json()["detail"]
    nan = system.http.post(
        goal, content=b'{"x": NaN, "y": 1}', headers={**a, "Content-Type": "application/json"}
    )
    assert nan.status_code == 422
    for body in ({"x": "1.5", "y": 1}, {"x": True, "y": 1}, {"x": 1e308, "y": 1}):
        r = system.http.post(goal, json=body, headers=a)
        assert r.status_code == 422 and len(r.text) < 1000, r.text
    from camera_sim.scenes import scene_by_name

    assert system.upload(scene_by_name("barrier")).status_code == 200
    walled = system.http.post(goal, json={"x": 3.2, "y": 1.5}, headers=a)
    assert walled.status_code == 409 and "barrier" in walled.json()["detail"]
    assert system.status()["state"] == "unreachable" and stopped(system)


def next_error(ws):
    """The next error reply, skipping the commands a UGV endpoint also receives."""
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline:
        reply = json.loads(ws.recv(timeout=5))
        if reply["type"] == "error":
            return reply
    raise AssertionError("no error reply")


def test_hostile_websocket_messages_leave_others_unaffected(running):
    system = running
    # The hostile clients carry markers: a second UGV on the disc marking is refused.
    intruder = system.ws + "/ws/ugv/intruder?marker=6"
    with connect(intruder, proxy=None, additional_headers=system.auth) as ws:
        for bad in (
            "not json",
            '{"type": "ack", "seq": 1, "t_recv": NaN, "t_apply": 1}',
            json.dumps({"type": "ack", "seq": 1, "t_recv": 1, "t_apply": 1, "x": "y" * 5000}),
            '{"type": "cmd"}',
        ):
            ws.send(bad)
            assert next_error(ws)["message"]
        ws.send(b"\x00\x01")
        assert "JSON text" in next_error(ws)["message"]
    with connect(system.ws + "/ws/camera", proxy=None, additional_headers=system.auth) as cam:
        cam.send("hello")
        assert "binary" in next_error(cam)["message"]
        cam.send(b"ISF1" + b"\0" * 40)
        assert next_error(cam)["message"]
    # Broken frames between good clock-sync replies are still broken frames in a row;
    # and however many there are, they draw a few error replies a second, not one each.
    with connect(system.ws + "/ws/camera", proxy=None, additional_headers=system.auth) as cam:
        # Replies are read while the frames go out: the server may close before the last
        # send, and what it said before closing must still be counted.
        with ThreadPoolExecutor(1) as pool:
            replies = pool.submit(read_until_closed, cam)
            try:
                for _ in range(30):
                    t = time.time()
                    cam.send(json.dumps({"type": "sync", "t1": t, "t2": t, "t3": t}))
                    cam.send(b"ISF1" + b"\0" * 40)
            except ConnectionClosed:
                pass
            received, closed = replies.result(timeout=30)
        assert closed.rcvd is not None and closed.rcvd.code == 1003
        errors = sum(json.loads(m)["type"] == "error" for m in received)
        assert 1 <= errors <= 8
    # The real UGV is connected as ugv1: a second client with its id gets nothing.
    with connect(system.ws + "/ws/ugv/ugv1", proxy=None, additional_headers=system.auth) as ws:
        with pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=5)
        assert info.value.rcvd is not None and info.value.rcvd.code == 1008
        assert "already connected" in info.value.rcvd.reason
    # A stand-in on the disc marking, which ugv1 carries: the camera could not tell
    # them apart, so it is refused (once, 15 connected, all listed at ugv1's pose).
    with connect(system.ws + "/ws/ugv/stand-in", proxy=None, additional_headers=system.auth) as ws:
        with pytest.raises(ConnectionClosed) as info:
            ws.recv(timeout=5)
        assert info.value.rcvd is not None and info.value.rcvd.code == 1008
        assert "disc marking" in info.value.rcvd.reason
    assert system.status()["connected"]
    flooder = system.ws + "/ws/ugv/flooder?marker=7"
    with connect(flooder, proxy=None, additional_headers=system.auth) as ws:
        with pytest.raises(ConnectionClosed) as info:
            for _ in range(5000):
                ws.send('{"type": "error", "code": "x", "message": "spam"}')
            ws.recv(timeout=5)
        assert info.value.rcvd is None or info.value.rcvd.code in (1008, 1003)
    assert system.http.get("/healthz").status_code == 200
    r = system.http.post("/api/ugvs/ugv1/goal", json={"x": 0.9, "y": 0.28}, headers=system.auth)
    assert r.status_code == 202
    wait_for(
        lambda: moving(system, 0.02) or system.status()["state"] == "arrived", 30, "the UGV to move"
    )


@pytest.mark.slow
def test_telemetry_streams_status_and_frames_and_a_stalled_client_costs_nothing(running):
    system = running
    with (
        pytest.raises(ConnectionClosed) as refused,
        connect(system.ws + "/ws/telemetry?token=wrong", proxy=None) as ws,
    ):
        ws.recv(timeout=5)
    assert refused.value.rcvd is not None and refused.value.rcvd.code == 4401
    url = f"{system.ws}/ws/telemetry?token={system.token}"
    with connect(url, proxy=None, max_size=2**21) as watcher:
        statuses, frames = [], []
        seen_before = system.metric("ispace_frames_total")
        t0 = time.monotonic()
        while time.monotonic() - t0 < WINDOW_S:
            msg = watcher.recv(timeout=5)
            if isinstance(msg, str):
                statuses.append(json.loads(msg))
            else:
                frames.append(msg)
        window_s = time.monotonic() - t0
        reading_fps = (system.metric("ispace_frames_total") - seen_before) / window_s
        # Rate-limited: status at 10 Hz and frames at 5 Hz (the camera sends 15). The
        # limits are ceilings, whatever the load, so they are checked against the window
        # as measured (one message of slack at each end); from below, only that both
        # stream: a loaded machine may send fewer, and that is allowed.
        assert 3 <= len(statuses) <= 10 * window_s + 2, (len(statuses), window_s)
        assert 2 <= len(frames) <= 5 * window_s + 2, (len(frames), window_s)
        assert frames[-1][:2] == b"\xff\xd8"  # plain JPEG, as the camera took it
        last = statuses[-1]
        assert last["type"] == "status" and last["workspace"]["width_px"] == 320
        assert last["ugvs"][0]["id"] == "ugv1" and last["ugvs"][0]["pose"] is not None
        # This client now stops reading: its socket fills, its updates are dropped, and
        # the control loop goes on at the camera's rate: the rate it had while this
        # client read, measured in the same run, so that a busy machine, which slows
        # both alike, cannot fail it. (Before the fix, a stalled client froze the loop:
        # a ratio near 0.)
        before = system.metric("ispace_frames_total")
        t1 = time.monotonic()
        r = system.http.post("/api/ugvs/ugv1/goal", json={"x": 3.7, "y": 2.0}, headers=system.auth)
        assert r.status_code == 202
        time.sleep(2 * WINDOW_S)  # the client's socket fills meanwhile
        stalled_fps = (system.metric("ispace_frames_total") - before) / (time.monotonic() - t1)
        assert stalled_fps > STALLED_RATIO * reading_fps, (stalled_fps, reading_fps)
        assert moving(system)
        with connect(url, proxy=None, max_size=2**21) as second:  # others still served
            assert json.loads(second.recv(timeout=5))["type"] == "status"


def test_dashboard_endpoints_explain_what_is_missing_or_wrong(system):
    system.start_server()
    page = system.http.get("/")
    assert page.status_code == 200 and "ispace-nav" in page.text
    assert system.http.get("/static/app.js").status_code == 200
    for url in ("/api/workspace", "/api/workspace/overlay/edges.png"):
        r = system.http.get(url, headers=system.auth)
        assert r.status_code == 404 and "upload one" in r.json()["detail"]
    secrets = system.http.get("/api/workspace/overlay/secrets.png", headers=system.auth)
    assert secrets.status_code == 422
    assert system.http.get("/static/../server/settings.py").status_code == 404
    system.start_ugv()
    system.start_camera()
    system.wait_seen()
    info = system.http.get("/api/workspace", headers=system.auth).json()
    assert info["width_px"] == 320 and info["uploaded"] is False and info["has_map"]
    overlay = system.http.get("/api/workspace/overlay/obstacles.png", headers=system.auth)
    assert overlay.status_code == 200 and overlay.content[:4] == b"\x89PNG"
    r = system.http.get("/api/ugvs/ugv1/plan", headers=system.auth)
    assert r.status_code == 404 and "set a goal" in r.json()["detail"]
    assert r.json()["error"] == "not_found"
    assert system.http.get("/api/ugvs/ugv1/plan?step=1", headers=system.auth).status_code == 422
    assert system.upload().json()["width_px"] == 320
    again = system.http.get("/api/workspace", headers=system.auth).json()
    assert again["version"] == info["version"] + 1
    system.set_goal()
    plan = system.http.get("/api/ugvs/ugv1/plan?step=16", headers=system.auth).json()
    assert plan["planner"] == "HarmonicPlan" and len(plan["path"]) > 50
    assert 100 < len(plan["arrows"]) <= 20 * 15
    _, _, dx, dy = plan["arrows"][0]
    assert math.hypot(dx, dy) == pytest.approx(1.0, abs=0.05)  # unit directions
