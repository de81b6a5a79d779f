import asyncio
import json

import pytest

from server.telemetry import TelemetryClient, TelemetryHub


class SlowSocket:
    """A browser that takes ``delay_s`` to take each message."""

    def __init__(self, delay_s: float = 0.0) -> None:
        self.delay_s = delay_s
        self.texts: list[dict] = []
        self.frames: list[bytes] = []

    async def send_text(self, data: str) -> None:
        await asyncio.sleep(self.delay_s)
        self.texts.append(json.loads(data))

    async def send_bytes(self, data: bytes) -> None:
        await asyncio.sleep(self.delay_s)
        self.frames.append(data)


def test_status_is_rate_limited_and_built_once_per_tick_for_all_clients():
    hub = TelemetryHub(status_hz=10.0, frame_hz=5.0)
    built = []

    def status():
        built.append(1)
        return {"n": len(built)}

    hub.publish(0.0, status)  # nobody watches: nothing is built
    assert built == []
    a, b = TelemetryClient(SlowSocket()), TelemetryClient(SlowSocket())
    hub.add(a)
    hub.add(b)
    for i in range(100):  # 1 s of frames at 100 Hz
        hub.publish(i * 0.01, status, b"jpeg%d" % i)
    assert len(built) == 10  # 10 Hz, and one JSON for both clients
    assert a.peek("status") == b.peek("status") == json.dumps({"n": 10}, separators=(",", ":"))


def test_a_slow_client_gets_the_newest_update_and_never_a_queue():
    async def scenario():
        hub = TelemetryHub(status_hz=1000.0, frame_hz=1000.0)
        slow, fast = SlowSocket(delay_s=0.05), SlowSocket()
        clients = [TelemetryClient(slow), TelemetryClient(fast)]
        for c in clients:
            hub.add(c)
        pumps = [asyncio.create_task(c.pump()) for c in clients]
        for i in range(40):  # 40 updates over ~0.2 s
            hub.publish(i * 0.005, lambda i=i: {"i": i}, b"%d" % i)
            await asyncio.sleep(0.005)
        await asyncio.sleep(0.3)
        for p in pumps:
            p.cancel()
        return slow, fast, clients

    slow, fast, clients = asyncio.run(scenario())
    assert slow.texts[-1] == {"i": 39} and slow.frames[-1] == b"39"  # it ends up current
    assert len(slow.texts) < 10  # most updates were dropped for the slow one ...
    assert clients[0].dropped > 30
    received = [m["i"] for m in slow.texts]
    assert received == sorted(received)  # ... and what it got is in order, never stale
    assert len(fast.texts) > 30  # the fast one was not held back by the slow one


def test_rates_must_be_positive():
    with pytest.raises(ValueError):
        TelemetryHub(status_hz=0.0)
