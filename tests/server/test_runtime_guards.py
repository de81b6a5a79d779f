"""What the runtime does with careless or hostile input: a reconnecting camera, goals in
a hurry, a refused goal, a new workspace mid-run, a second UGV with the same id."""

import asyncio
import json
import time

import cv2
import numpy as np
import pytest

from server.runtime import GoalCancelled, UGVBusy
from server.store import StoreUnavailable
from shared.errors import BadImage, GoalOccupied, GoalOutOfBounds
from shared.wire import AckMsg, WireError
from tests.server.live_runtime import Outbox

GOAL = (3.7, 2.0)
IN_OBSTACLE = (0.7, 2.3)


def run(coro):
    return asyncio.run(coro)


async def navigating(make_live, **settings):
    live = make_live(**settings)
    link = await live.start()
    await live.runtime.set_goal("ugv1", GOAL)
    await live.frame_at(*live.scene.start[:2])
    assert link.snapshot().model_dump()["state"] == "navigating"
    return live, link


def test_a_reconnected_camera_numbering_from_one_is_followed(make_live):
    async def main():
        live, link = await navigating(make_live)
        x, y, _ = live.scene.start
        for _ in range(30):  # a long-running camera's numbers
            await live.frame_at(x, y)
        live.reconnect_camera()
        before = len(live.outbox.sent)
        for k in range(3):
            await live.frame_at(x + 0.01 * k, y)
        assert len(live.outbox.sent) == before + 3  # a command for every new frame
        assert link.snapshot().model_dump()["state"] == "navigating"
        # The UGV refuses a command numbered at or below one it had: the numbers the
        # server gives its commands keep rising whatever the camera's do.
        seqs = [json.loads(m)["seq"] for m in live.outbox.sent]
        assert seqs == sorted(set(seqs))

    run(main())


def test_a_frame_from_the_future_is_refused_and_blocks_nothing(make_live):
    async def main():
        live, _ = await navigating(make_live)
        x, y, _ = live.scene.start
        with pytest.raises(WireError, match="future"):
            await live.frame_at(x, y, t_capture=time.time() + 3600)
        before = len(live.outbox.sent)
        await live.frame_at(x, y)
        assert len(live.outbox.sent) == before + 1

    run(main())


def test_goals_sent_at_once_leave_one_open_run_for_the_goal_driven(make_live):
    async def main():
        live, link = await navigating(make_live)
        goals = [(3.2 + 0.05 * k, 2.0) for k in range(10)]
        await asyncio.gather(*(live.runtime.set_goal("ugv1", g) for g in goals))
        live.runtime.finish_runs(force=True)
        runs = live.runtime.store.runs()
        open_runs = [r for r in runs if r["end_state"] is None]
        assert [r["run_id"] for r in open_runs] == [link.run_id]
        assert (open_runs[0]["goal_x"], open_runs[0]["goal_y"]) == link.navigator.goal_xy
        assert {r["end_state"] for r in runs if r["run_id"] != link.run_id} == {"replaced"}

    run(main())


def test_a_refused_goal_leaves_the_current_run_alone(make_live):
    async def main():
        live, link = await navigating(make_live)
        run_id = link.run_id
        with pytest.raises(GoalOccupied):
            await live.runtime.set_goal("ugv1", IN_OBSTACLE)
        with pytest.raises(GoalOutOfBounds):
            await live.runtime.set_goal("ugv1", (4.5, 1.0))  # off the 4 x 3 m map
        assert link.run_id == run_id and link.navigator.goal_xy == GOAL
        assert link.snapshot().model_dump()["state"] == "navigating"

    run(main())


def test_a_goal_cancelled_while_planned_opens_no_run(make_live):
    async def main():
        live, link = await navigating(make_live)
        planning = asyncio.create_task(live.runtime.set_goal("ugv1", (3.4, 2.0)))
        await asyncio.sleep(0)  # the plan is now in its thread
        live.runtime.cancel("ugv1")
        with pytest.raises(GoalCancelled):
            await planning
        live.runtime.finish_runs(force=True)
        assert link.run_id is None
        assert all(r["end_state"] is not None for r in live.runtime.store.runs())

    run(main())


def test_a_new_workspace_mid_run_ends_the_run_and_says_why(make_live):
    async def main():
        live, link = await navigating(make_live)
        run_id = link.run_id
        await live.runtime.upload_workspace(live.workspace_png())
        live.runtime.finish_runs(force=True)
        assert live.runtime.store.run(run_id)["end_state"] == "workspace_replaced"
        status = link.snapshot().model_dump()
        assert status["state"] == "idle" and "set the goal again" in status["error"]

    run(main())


def test_a_new_workspace_leaves_a_ugv_that_acts_on_no_command_yet_held_still(make_live):
    """The UGV connected before the upload and has acted on no command yet (its clock
    sync is not complete). The Navigators made for the new map used to take it for
    synced: a goal given at once drove it with commands it refused as unsynced, while
    the predictor took them as driven (6.8 cm off the path at 0.6 s, over the real
    link)."""

    async def main():
        live = make_live()
        link = live.runtime.ugv_connected("ugv1", live.outbox)
        await live.frame_at(*live.scene.start[:2])  # before the upload: the first frame
        assert link.snapshot().model_dump()["synced"] is False
        await live.runtime.upload_workspace(live.workspace_png())
        assert link.snapshot().model_dump()["synced"] is False  # a new map, the same link
        await live.runtime.set_goal("ugv1", GOAL)
        for _ in range(3):
            await live.frame_at(*live.scene.start[:2])
            command = json.loads(live.outbox.sent[-1])
            assert command["linear_x"] == 0.0 and command["angular_z"] == 0.0
        t = time.time()
        ack = AckMsg(seq=command["seq"], t_recv=t, t_apply=t, accepted=True, verdict="accepted")
        live.runtime.on_ack(link, ack)
        assert link.snapshot().model_dump()["synced"] is True
        await live.frame_at(*live.scene.start[:2])
        assert json.loads(live.outbox.sent[-1])["linear_x"] > 0  # now it drives

    run(main())


def test_a_workspace_unlike_the_cameras_frames_is_refused(make_live):
    async def main():
        live, _ = await navigating(make_live)
        big = cv2.resize(live.camera.frame(None), (640, 480))
        _, png = cv2.imencode(".png", big)
        with pytest.raises(BadImage, match="320x240 px and this image is 640x480"):
            await live.runtime.upload_workspace(png.tobytes())

    run(main())


def test_a_workspace_larger_than_the_planning_limit_is_refused(make_live):
    async def main():
        live = make_live(max_workspace_pixels=100 * 100)
        _, png = cv2.imencode(".png", np.full((240, 320, 3), 200, np.uint8))
        with pytest.raises(BadImage, match="at most 10000 px"):
            await live.runtime.upload_workspace(png.tobytes())

    run(main())


def test_a_second_connection_cannot_take_a_connected_ugv(make_live):
    async def main():
        live, link = await navigating(make_live)
        with pytest.raises(UGVBusy, match="already connected"):
            live.runtime.ugv_connected("ugv1", object())  # type: ignore[arg-type]
        assert link.sender is live.outbox

    run(main())


def test_a_dropped_ugv_link_pauses_the_run_until_it_is_back(make_live):
    async def main():
        live, link = await navigating(make_live)
        x, y, _ = live.scene.start
        live.runtime.ugv_disconnected(link, live.outbox)
        status = link.snapshot().model_dump()
        assert status["state"] == "ugv_lost" and "link dropped" in status["error"]
        await live.frame_at(x, y)  # seen, but not commandable: still lost
        assert link.snapshot().model_dump()["state"] == "ugv_lost"
        live.runtime.ugv_connected("ugv1", live.outbox)
        await live.frame_at(x, y)
        status = link.snapshot().model_dump()
        assert status["state"] == "navigating" and link.run_id is not None
        assert status["error"] is None  # the link's trouble is over

    run(main())


def test_ugvs_that_come_and_go_are_forgotten_and_their_number_is_capped(make_live):
    async def main():
        live = make_live(max_ugvs=3)
        link = await live.start()
        for k in range(20):  # ids that connect and leave, idle
            other = Outbox()
            passing = live.runtime.ugv_connected(f"passing-{k}", other, marker=k % 8)
            live.runtime.ugv_disconnected(passing, other)
        assert set(live.runtime.ugvs) == {"ugv1"}
        stay = [Outbox(), Outbox()]
        for k, outbox in enumerate(stay):
            live.runtime.ugv_connected(f"stay-{k}", outbox, marker=k)
        with pytest.raises(UGVBusy, match="limit"):
            live.runtime.ugv_connected("one-too-many", Outbox(), marker=5)
        # A UGV gone mid-run is kept: its run goes on when it is back.
        await live.runtime.set_goal("ugv1", GOAL)
        live.runtime.ugv_disconnected(link, live.outbox)
        assert "ugv1" in live.runtime.ugvs

    run(main())


def test_a_goal_the_store_cannot_record_is_not_driven(make_live):
    async def main():
        live = make_live()
        link = await live.start()

        def refuse(*args, **kwargs):
            raise StoreUnavailable("cannot start a run in the run store x: disk I/O error")

        live.runtime.store.start_run = refuse  # type: ignore[method-assign]
        with pytest.raises(StoreUnavailable):
            await live.runtime.set_goal("ugv1", GOAL)
        assert link.snapshot().model_dump()["state"] == "idle" and link.run_id is None
        await live.frame_at(*live.scene.start[:2])
        sent = json.loads(live.outbox.sent[-1])
        assert sent["linear_x"] == 0.0 and sent["angular_z"] == 0.0

    run(main())


def test_a_second_ugv_on_the_disc_marking_is_refused(make_live):
    """The camera tells UGVs without a marker apart by nothing: the second would be
    steered by the first's pose (once, 15 stand-ins were all listed at ugv1's)."""

    async def main():
        live = make_live()
        await live.start()  # ugv1, on the disc marking
        with pytest.raises(UGVBusy, match=r"disc marking already.*--marker"):
            live.runtime.ugv_connected("stand-in", Outbox())
        marked = live.runtime.ugv_connected("ugv2", Outbox(), marker=1)  # told apart
        assert marked.marker == 1
        assert set(live.runtime.ugvs) == {"ugv1", "ugv2"}

    run(main())
