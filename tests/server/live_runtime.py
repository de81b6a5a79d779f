"""The real server runtime in process, fed rendered camera frames: only the UGV's socket
is a stand-in (an outbox that collects what the server sends)."""

from __future__ import annotations

import time
from pathlib import Path

import cv2

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from server.runtime import ServerRuntime, UGVLink
from server.settings import ServerSettings
from shared.wire import encode_frame


class Outbox:
    """The UGV's end of the command socket."""

    def __init__(self) -> None:
        self.sent: list[str] = []

    def put_latest(self, slot: str, data: str) -> None:
        self.sent.append(data)

    def drop(self, reason: str, kind: str) -> None:
        self.dropped = (reason, kind)


class LiveRuntime:
    def __init__(self, tmp: Path, scene: str = "several-boxes", **settings: object) -> None:
        self.runtime = ServerRuntime(
            ServerSettings(token="t", db_path=tmp / "runs.sqlite3", **settings)  # type: ignore[arg-type]
        )
        self.scene = scene_by_name(scene)
        self.camera = Camera(self.scene)
        self.seq = 0
        self.source = self.runtime.new_camera_source()
        self.outbox = Outbox()
        self.link: UGVLink | None = None

    def workspace_png(self) -> bytes:
        ok, png = cv2.imencode(".png", self.camera.frame(None))
        assert ok
        return png.tobytes()

    async def start(self) -> UGVLink:
        """Upload the empty workspace, connect the UGV, and show it at the start."""
        await self.runtime.upload_workspace(self.workspace_png())
        self.link = self.runtime.ugv_connected("ugv1", self.outbox)
        await self.frame_at(*self.scene.start[:2])
        return self.link

    async def frame_at(self, x: float, y: float, t_capture: float | None = None) -> None:
        self.seq += 1
        jpeg = self.camera.jpeg((x, y, self.scene.start[2]))
        t = time.time() if t_capture is None else t_capture
        await self.runtime.on_frame(encode_frame(self.seq, t, jpeg), None, self.source)

    def reconnect_camera(self) -> None:
        """A new camera connection: it numbers its frames from 1 again."""
        self.source, self.seq = self.runtime.new_camera_source(), 0
