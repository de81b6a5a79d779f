"""Faults the runtime must ride out: a stalled peer, a link too slow to drive on, a
camera that dies, and runs left open by a server that died."""

import asyncio
import json
import time

import pytest

from server.peers import Outbox as PeerOutbox
from server.runtime import ServerRuntime
from server.settings import ServerSettings
from shared.wire import AckMsg
from tests.server.live_runtime import LiveRuntime
from tests.server.records import record

GOAL = (3.7, 2.0)


class StalledSocket:
    """A peer that never reads: every send waits for ever."""

    async def send_text(self, data: str) -> None:
        await asyncio.Future()

    async def send_bytes(self, data: bytes) -> None:
        await asyncio.Future()


async def navigating(live: LiveRuntime):
    link = await live.start()
    await live.runtime.set_goal("ugv1", GOAL)
    await live.frame_at(*live.scene.start[:2])
    assert link.snapshot().model_dump()["state"] == "navigating"
    return link


def ack(seq: int, verdict: str = "accepted", age_s: float | None = 0.05) -> AckMsg:
    t = time.time()
    return AckMsg(
        seq=seq, t_recv=t, t_apply=t, accepted=verdict == "accepted", verdict=verdict, age_s=age_s
    )


def last_command(live: LiveRuntime) -> dict:
    return json.loads(live.outbox.sent[-1])


def test_a_stalled_peer_beside_a_ugv_never_holds_up_the_frame_loop(make_live):
    async def main():
        live = make_live(pose_gate="off")  # its frames move the UGV 1 cm a few ms apart
        await navigating(live)
        stalled = PeerOutbox(StalledSocket(), send_timeout_s=0.3)
        live.runtime.ugv_connected("stall", stalled, marker=3)
        pump = asyncio.create_task(stalled.pump())
        x, y, _ = live.scene.start
        before = len(live.outbox.sent)
        for k in range(20):
            # Before the fix the loop awaited each link's send in turn: this waited for ever.
            await asyncio.wait_for(live.frame_at(x + 0.01 * k, y), 1.0)
        assert len(live.outbox.sent) == before + 20  # ugv1 had a command every frame
        assert stalled.pending == 1  # the stalled peer: only its newest command waits
        with pytest.raises(Exception, match="took no message"):
            await pump

    asyncio.run(main())


def test_a_link_the_ugv_finds_too_slow_pauses_the_run_and_says_why(make_live):
    async def main():
        live = make_live(pose_gate="off")  # its frames move the UGV cm a few ms apart
        link = await navigating(live)
        x, y, _ = live.scene.start
        for k in range(3):  # the UGV refuses three commands in a row as too old
            await live.frame_at(x + 0.01 * k, y)
            live.runtime.on_ack(link, ack(last_command(live)["seq"], "stale", age_s=1.6))
        status = link.snapshot().model_dump()
        assert status["state"] == "link_too_slow" and status["run_id"] is not None
        assert "ISPACE_UGV_MAX_AGE_S" in status["error"] and status["command_age_s"] == 1.6
        await live.frame_at(x + 0.05, y)
        assert last_command(live)["linear_x"] == 0.0  # held still while it lasts
        for _ in range(3):  # fresh again
            await live.frame_at(x + 0.05, y)
            live.runtime.on_ack(link, ack(last_command(live)["seq"]))
        await live.frame_at(x + 0.05, y)
        status = link.snapshot().model_dump()
        assert status["state"] == "navigating" and status["error"] is None
        assert last_command(live)["linear_x"] > 0.0

    asyncio.run(main())


def test_one_stale_acknowledgement_is_not_a_slow_link(make_live):
    async def main():
        live = make_live()
        link = await navigating(live)
        live.runtime.on_ack(link, ack(last_command(live)["seq"], "stale"))
        await live.frame_at(*live.scene.start[:2])
        assert link.snapshot().model_dump()["state"] == "navigating"

    asyncio.run(main())


def test_commands_echo_the_newest_acknowledgement_for_the_ugvs_clock(make_live):
    async def main():
        live = make_live()
        link = await navigating(live)
        assert last_command(live)["ack_seq"] is None
        seq = last_command(live)["seq"]
        before = time.time()
        live.runtime.on_ack(link, ack(seq))
        await live.frame_at(*live.scene.start[:2])
        command = last_command(live)
        assert command["ack_seq"] == seq and before <= command["t_ack_recv"] <= time.time()

    asyncio.run(main())


def test_when_the_last_camera_leaves_every_ugv_is_stopped_at_once(make_live):
    async def main():
        live = make_live()
        link = await navigating(live)
        live.runtime.on_ack(link, ack(last_command(live)["seq"]))  # the UGV is in step
        x, y, _ = live.scene.start
        await live.frame_at(x + 0.02, y)
        assert last_command(live)["linear_x"] > 0.0
        sent = len(live.outbox.sent)
        live.runtime.camera_disconnected()  # LiveRuntime's camera was its only one
        assert len(live.outbox.sent) == sent + 1  # a stop, without waiting for a timeout
        stop = last_command(live)
        assert stop["linear_x"] == 0.0 and stop["angular_z"] == 0.0
        assert link.snapshot().model_dump()["state"] == "ugv_lost"

    asyncio.run(main())


def test_runs_left_open_by_a_dead_server_are_closed_as_interrupted(tmp_path):
    settings = ServerSettings(token="t", db_path=tmp_path / "runs.sqlite3")
    first = ServerRuntime(settings)
    run_id = first.store.start_run("ugv1", GOAL, (0.3, 0.3, 0.0))
    t0 = time.time()
    for k in range(5):
        x = 0.3 + 0.01 * k
        first.store.add_sample(
            record(run_id, t0 + 0.1 * k, seq=k, true_x=x, true_y=0.3, est_x=x, est_y=0.3)
        )
    first.store.flush()
    first.store.close()  # as a kill -9 leaves it: the run never ended
    second = ServerRuntime(settings)
    try:
        run = second.store.run(run_id)
        assert run["end_state"] == "interrupted"
        assert run["ended_at"] == pytest.approx(t0 + 0.4)  # its last stored sample
        assert run["metrics"]["samples"] == 5
        assert run["metrics"]["driven_m"] == pytest.approx(0.04)
        assert second.metrics.interrupted_runs._value.get() == 1
    finally:
        second.close()
    third = ServerRuntime(settings)  # a closed run is left alone
    try:
        assert third.close_interrupted_runs() == []
    finally:
        third.close()


def jpeg_bomb() -> bytes:
    """The review's 632-byte JPEG: a 0xFF fill byte before an SOF that declares
    20000 x 20000 px (1.2 GB of pixels) over a 16 x 16 image."""
    import struct

    import cv2
    import numpy as np

    ok, enc = cv2.imencode(".jpg", np.zeros((16, 16, 3), np.uint8))
    assert ok
    data = bytearray(enc.tobytes())
    i = data.find(b"\xff\xc0")
    data[i + 5 : i + 9] = struct.pack("!HH", 20000, 20000)
    data[i:i] = b"\xff"
    return bytes(data)


def test_a_jpeg_bomb_upload_is_refused_before_it_is_decoded(make_live):
    from shared.errors import BadImage

    async def main():
        live = make_live()
        t0 = time.perf_counter()
        with pytest.raises(BadImage, match="20000x20000"):
            await live.runtime.upload_workspace(jpeg_bomb())
        return time.perf_counter() - t0

    # Before: 9.5 s and 2.66 GB. The refusal reads the header (milliseconds): the 1 s
    # bound is far above it on any machine and far below the decode it replaces.
    assert asyncio.run(main()) < 1.0


def test_a_jpeg_bomb_camera_frame_is_refused_and_the_ugv_keeps_its_commands(make_live):
    from shared.errors import BadImage
    from shared.wire import encode_frame

    async def main():
        live = make_live()
        await navigating(live)
        before = len(live.outbox.sent)
        with pytest.raises(BadImage):
            await live.runtime.on_frame(encode_frame(99, time.time(), jpeg_bomb()), None, 1)
        await live.frame_at(*live.scene.start[:2])
        assert len(live.outbox.sent) == before + 1

    asyncio.run(main())


def test_a_frame_unlike_the_workspace_is_refused_before_decoding(make_live, monkeypatch):
    import cv2

    from shared import images
    from shared.errors import BadImage
    from shared.wire import encode_frame

    async def main():
        live = make_live()
        await navigating(live)
        _, big = cv2.imencode(".jpg", cv2.resize(live.camera.frame(None), (640, 480)))
        decoded = []
        real = images.cv2.imdecode
        monkeypatch.setattr(
            images.cv2, "imdecode", lambda *a, **k: decoded.append(1) or real(*a, **k)
        )
        with pytest.raises(BadImage, match="640x480"):
            await live.runtime.on_frame(encode_frame(99, time.time(), big.tobytes()), None, 1)
        assert decoded == []
        await live.frame_at(*live.scene.start[:2])
        assert decoded == [1]  # frames of the workspace's size are still decoded

    asyncio.run(main())


def test_a_second_upload_while_one_is_processed_is_refused(make_live):
    from server.runtime import WorkspaceBusy

    async def main():
        live = make_live()
        png = live.workspace_png()
        first = asyncio.create_task(live.runtime.upload_workspace(png))
        await asyncio.sleep(0)
        with pytest.raises(WorkspaceBusy, match="when it is done"):
            await live.runtime.upload_workspace(png)
        await first
        await live.runtime.upload_workspace(png)  # and then it is taken

    asyncio.run(main())


def test_a_ugv_connection_that_acknowledges_nothing_is_dropped(make_live):
    async def main():
        live = make_live(ugv_ack_timeout_s=0.2)
        link = await navigating(live)
        x, y, _ = live.scene.start
        await live.frame_at(x, y)
        live.runtime.on_ack(link, ack(last_command(live)["seq"]))  # alive so far
        live.runtime._drop_if_silent(link, time.time() + 0.15)
        assert not hasattr(live.outbox, "dropped")
        await live.frame_at(x, y)  # then silence
        live.runtime._drop_if_silent(link, time.time() + 0.3)
        reason, kind = live.outbox.dropped
        assert kind == "no_ack" and "no acknowledgement" in reason

    asyncio.run(main())
