"""A frame's capture time on the server's clock, when the clock sync is unsure."""

import pytest

from shared.clock import ClockSync
from shared.wire import WireError, encode_frame


def slowed_sync(now: float, reply_wait_s: float) -> ClockSync:
    """The one exchange so far with a camera on our own clock, whose reply waited
    ``reply_wait_s`` for a loaded server to read it: the offset looks half that behind."""
    clock = ClockSync()
    t1 = now - reply_wait_s - 0.002
    clock.add(t1, t1 + 0.001, t1 + 0.001, now)
    return clock


def test_a_frame_within_the_clock_uncertainty_of_now_is_taken(make_live):
    live = make_live()
    runtime, jpeg = live.runtime, live.camera.jpeg(live.scene.start)
    now = runtime.clock()
    clock = slowed_sync(now, reply_wait_s=1.2)
    assert clock.offset_s == pytest.approx(-0.6, abs=0.01)
    # Captured just now, on a clock the estimate puts 0.6 s behind: it looks 0.6 s in
    # the future, more than the 0.5 s allowed, but within what the estimate is sure of
    # (half its round trip). It was refused, and 20 in a row dropped the camera.
    frame = runtime.admit_frame(encode_frame(1, now, jpeg), clock)
    assert frame.t_capture == pytest.approx(now + 0.6, abs=0.01)
    # A capture beyond both is still refused.
    with pytest.raises(WireError, match="future"):
        runtime.admit_frame(encode_frame(2, runtime.clock() + 0.6, jpeg), clock)
