"""The live Foxglove publisher in the real runtime: off, it is not there at all; on,
with nobody subscribed, it builds no message (the SDK says nobody takes them)."""

from __future__ import annotations

import asyncio
import socket

import pytest

from server.viz import live as live_view
from server.viz import messages as fm
from shared.errors import InvalidParameter


def test_off_by_default_there_is_no_publisher(make_live) -> None:
    assert make_live().runtime.foxglove is None


def test_unwatched_it_builds_nothing(make_live, monkeypatch: pytest.MonkeyPatch) -> None:
    built: list[str] = []
    for name in ("compressed_image", "map_grid", "field_grid", "pose_in_frame", "ideal_path"):
        real = getattr(fm, name)

        def spy(*args: object, _name: str = name, _real: object = real) -> object:
            built.append(_name)
            return _real(*args)  # type: ignore[operator]

        monkeypatch.setattr(fm, name, spy)
    live = make_live(foxglove_port=0)  # any free port
    publisher = live.runtime.foxglove
    assert isinstance(publisher, live_view.FoxglovePublisher) and publisher.port > 0

    async def drive() -> None:
        await live.start()
        await live.runtime.set_goal("ugv1", live.scene.goal_xy)
        x, y = live.scene.start[:2]
        for k in range(5):
            await live.frame_at(x + 0.01 * k, y)
        await asyncio.sleep(0)  # the publisher runs after the frame's commands

    asyncio.run(drive())
    assert built == []
    assert publisher.topics.channel(fm.MAP_TOPIC, fm.Grid) is not None  # advertised


def test_a_port_in_use_is_one_clear_error(tmp_path) -> None:
    from tests.server.live_runtime import LiveRuntime

    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(InvalidParameter, match="--foxglove-port"):
            LiveRuntime(tmp_path, foxglove_port=port)
