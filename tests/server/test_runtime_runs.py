"""A run's record waits for the acknowledgements of its last commands (in process: the
real runtime, store and camera images; only the UGV's socket is a stand-in)."""

import asyncio
import math
import time

import cv2

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from server.runtime import ServerRuntime
from server.settings import ServerSettings
from shared.wire import AckMsg, encode_frame


class Outbox:
    """The UGV's end of the command socket: it only collects what the server sends."""

    def __init__(self) -> None:
        self.sent: list[str] = []

    async def send_text(self, data: str) -> None:
        self.sent.append(data)


async def arrive(tmp_path):
    """A runtime whose UGV has just arrived; its commands are all still unacknowledged."""
    runtime = ServerRuntime(ServerSettings(token="t", db_path=tmp_path / "runs.sqlite3"))
    scene = scene_by_name("several-boxes")
    camera = Camera(scene)
    ok, png = cv2.imencode(".png", camera.frame(None))
    assert ok
    await runtime.upload_workspace(png.tobytes())
    link = runtime.link("ugv1", create=True)
    link.sender = Outbox()
    x, y, theta = scene.start
    seq = 0

    async def frame_at(px: float, py: float) -> None:
        nonlocal seq
        seq += 1
        await runtime.on_frame(encode_frame(seq, time.time(), camera.jpeg((px, py, theta))))

    await frame_at(x, y)
    goal = (x + 0.3, y)
    run_id = (await runtime.set_goal("ugv1", goal))["run_id"]
    for k in range(1, 7):  # the UGV "drives" straight to the goal
        await frame_at(x + 0.05 * k, y)
    assert link.status()["state"] == "arrived"
    return runtime, link, run_id


def ack(seq: int, x: float, y: float) -> AckMsg:
    t = time.time()
    return AckMsg(seq=seq, t_recv=t, t_apply=t, true_x=x, true_y=y, true_theta=0.0)


def test_acknowledgements_after_arrival_still_reach_the_run(tmp_path):
    async def main():
        runtime, link, run_id = await arrive(tmp_path)
        try:
            assert runtime.store.run(run_id)["end_state"] is None  # waiting for acks
            for seq in sorted(link.unacked):
                runtime.on_ack(link, ack(seq, 0.3, 0.3))
            run = runtime.store.run(run_id)
            assert run["end_state"] == "arrived"
            samples = runtime.store.samples(run_id)
            assert len(samples) >= 4 and all(s["true_x"] == 0.3 for s in samples)
            assert run["metrics"]["scored_on"] == "truth"
            assert run["metrics"]["samples"] == len(samples)
        finally:
            runtime.close()

    asyncio.run(main())


def test_a_run_is_completed_without_acks_once_they_are_overdue(tmp_path):
    async def main():
        runtime, _, run_id = await arrive(tmp_path)
        try:
            runtime.finish_runs()
            assert runtime.store.run(run_id)["end_state"] is None  # not overdue yet
            runtime.closing[0].deadline = time.time() - 1.0
            runtime.finish_runs()
            run = runtime.store.run(run_id)
            assert run["end_state"] == "arrived" and not runtime.closing
            samples = runtime.store.samples(run_id)
            assert samples and all(s["true_x"] is None for s in samples)  # kept, untrue
            assert run["metrics"]["scored_on"] == "estimate"
            assert math.isfinite(run["metrics"]["err_max_cm"])
        finally:
            runtime.close()

    asyncio.run(main())


def test_stopping_the_server_completes_a_closing_run(tmp_path):
    async def main():
        runtime, _, run_id = await arrive(tmp_path)
        runtime.close()
        return run_id

    run_id = asyncio.run(main())
    runtime = ServerRuntime(ServerSettings(token="t", db_path=tmp_path / "runs.sqlite3"))
    try:
        assert runtime.store.run(run_id)["end_state"] == "arrived"
    finally:
        runtime.close()
