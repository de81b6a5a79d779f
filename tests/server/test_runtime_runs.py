"""A run's record waits for the acknowledgements of its last commands."""

import asyncio
import math
import time

from server.runtime import ServerRuntime
from server.settings import ServerSettings
from shared.wire import AckMsg
from tests.server.live_runtime import LiveRuntime


async def arrive(tmp_path):
    """A runtime whose UGV has just arrived; its commands are all still unacknowledged."""
    # The frames teleport the UGV 5 cm a frame, a few ms apart: no gate would believe it.
    live = LiveRuntime(tmp_path, pose_gate="off")
    link = await live.start()
    x, y, _ = live.scene.start
    run_id = (await live.runtime.set_goal("ugv1", (x + 0.3, y))).run_id
    for k in range(1, 7):  # the UGV "drives" straight to the goal
        await live.frame_at(x + 0.05 * k, y)
    assert link.snapshot().model_dump()["state"] == "arrived"
    return live.runtime, link, run_id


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
        runtime, link, run_id = await arrive(tmp_path)
        try:
            runtime.finish_runs()
            assert runtime.store.run(run_id)["end_state"] is None  # not overdue yet
            link.closing[0].deadline = time.time() - 1.0
            runtime.finish_runs()
            run = runtime.store.run(run_id)
            assert run["end_state"] == "arrived" and not link.closing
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
