"""A camera latency is never negative: a frame cannot arrive before it was captured.

The capture time comes on the camera's clock and is put on the server's by the clock
estimate, which may be off by up to half the round trip it trusts (more on a loaded
machine, where a sync reply waits for the event loop). When the estimate puts the
capture after the frame's arrival, the difference is the estimate's error, not a
latency: the status showed ``camera_latency_s: -0.0186`` just after an arrival."""

from __future__ import annotations

import asyncio
import json
import time

from tests.server.live_runtime import LiveRuntime


def test_a_frame_the_clock_estimate_puts_in_the_future_has_no_negative_latency(make_live):
    async def main() -> None:
        live: LiveRuntime = make_live()
        link = await live.start()
        x, y, _ = live.scene.start
        for ahead in (0.0186, 0.2, 0.45):  # all within the 0.5 s a frame may be ahead
            before = time.time()
            await live.frame_at(x, y, t_capture=time.time() + ahead)
            status = link.snapshot()
            assert status.camera_latency_s is not None
            assert 0.0 <= status.camera_latency_s <= time.time() - before
            gsm = link.navigator.gsm
            assert gsm is not None and gsm.camera_latency.srtt is not None
            assert gsm.camera_latency.srtt >= 0.0
            # The command answers a frame captured no later than it was sent.
            command = json.loads(live.outbox.sent[-1])
            assert command["t_capture"] <= command["t_sent"]
        assert live.runtime.metrics.camera_latency._value.get() >= 0.0

    asyncio.run(main())
