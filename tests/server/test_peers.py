"""The per-peer outbox: offering never waits, newest wins, and a stalled peer is found."""

import asyncio

import pytest

from server.peers import Outbox, PeerTooSlow, TokenBucket


class Socket:
    """A peer's socket; ``stalled`` makes every send wait for ever, as uvicorn's does
    for a client whose receive buffer is full."""

    def __init__(self, stalled: bool = False) -> None:
        self.stalled = stalled
        self.got: list[str | bytes] = []

    async def send_text(self, data: str) -> None:
        if self.stalled:
            await asyncio.Future()
        self.got.append(data)

    async def send_bytes(self, data: bytes) -> None:
        if self.stalled:
            await asyncio.Future()
        self.got.append(data)


def test_newest_wins_per_slot_and_the_fifo_keeps_order_within_its_bound():
    async def main():
        socket = Socket()
        box = Outbox(socket, max_queued=3)
        for k in range(10):
            box.put_latest("cmd", f"cmd{k}")
        for k in range(5):
            box.put(f"sync{k}")
        pump = asyncio.create_task(box.pump())
        await asyncio.sleep(0.01)
        box.close()
        await pump
        return socket.got, box

    got, box = asyncio.run(main())
    assert got == ["cmd9", "sync0", "sync1", "sync2"]
    assert box.dropped == 9 + 2


def test_error_replies_are_rate_limited():
    box = Outbox(Socket(), errors_per_s=2.0, error_burst=5, max_queued=100)
    sent = sum(box.put_error("bad") for _ in range(90))  # a burst of 90 bad messages
    assert sent == 5 and box.errors_suppressed == 85


def test_token_bucket_refills_at_its_rate():
    bucket = TokenBucket(rate=2.0, burst=2)
    assert [bucket.take(0.0) for _ in range(3)] == [True, True, False]
    assert bucket.take(0.4) is False and bucket.take(0.6) is True


def test_a_stalled_peer_costs_the_offering_side_nothing_and_misses_its_deadline():
    async def main():
        box = Outbox(Socket(stalled=True), send_timeout_s=0.2)
        pump = asyncio.create_task(box.pump())
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        for k in range(1000):  # the frame loop offering commands: never waits
            box.put_latest("cmd", f"cmd{k}")
        # 1000 offers of a dict entry each: microseconds. 0.1 s is the "never waits"
        # bound, thousands of times over; a wait on the stalled socket would be 0.2 s.
        assert loop.time() - t0 < 0.1 and box.pending == 1
        with pytest.raises(PeerTooSlow, match=r"0\.2 s"):
            await pump
        return loop.time() - t0

    # The deadline is 0.2 s: not before it, and within 0.8 s more of scheduling slack.
    assert 0.2 <= asyncio.run(main()) < 1.0


def test_a_closed_outbox_takes_nothing_more():
    box = Outbox(Socket())
    box.close()
    box.put_latest("cmd", "x")
    assert not box.put("y") and box.pending == 0


def test_flush_lets_the_sender_hand_over_what_waits_and_gives_up_on_a_stalled_one():
    async def main(stalled):
        socket = Socket(stalled=stalled)
        box = Outbox(socket, send_timeout_s=5.0)
        pump = asyncio.create_task(box.pump())
        for k in range(3):
            box.put_error(f"error{k}")
        loop = asyncio.get_running_loop()
        t0 = loop.time()
        await box.flush(0.3)
        waited = loop.time() - t0
        box.close()
        pump.cancel()
        return socket.got, waited

    got, waited = asyncio.run(main(stalled=False))
    # Handed over at once (a fake socket takes each at once), so less than the 0.3 s
    # it would wait for a stalled one: the bound is the flush's own limit.
    assert got == ["error0", "error1", "error2"] and waited < 0.3
    got, waited = asyncio.run(main(stalled=True))
    assert got == [] and waited >= 0.3
