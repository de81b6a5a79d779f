"""The live Foxglove view of the real system: a protocol client of our own (the few
messages a viewer needs, from the spec of foxglove.websocket.v1) against the server's
``--foxglove-port``, checked against the server's own HTTP status."""

from __future__ import annotations

import base64
import json
import struct
import time
from typing import Any

import numpy as np
import pytest
from websockets.exceptions import InvalidStatus
from websockets.sync.client import ClientConnection, connect
from websockets.typing import Subprotocol

from experiments.launcher import free_port, wait_for
from tests.foxglove_decode import decode, grid_cells, yaw

pytestmark = [pytest.mark.integration, pytest.mark.slow]

# The protocol's name, and the name the SDK (0.30) gives the same protocol; a viewer
# offers both, the SDK picks its own.
SUBPROTOCOLS = ["foxglove.websocket.v1", "foxglove.sdk.v1"]
MESSAGE_DATA = 1  # opcode of a binary messageData frame


class ProtocolClient:
    """A Foxglove WebSocket client: serverInfo and advertise in, subscribe out,
    messageData (opcode 1: u32 subscription, u64 log time in ns, payload) decoded by the
    schema the channel advertises (protobuf's FileDescriptorSet, or JSON)."""

    def __init__(self, ws: ClientConnection) -> None:
        self.ws = ws
        self.server_info: dict[str, Any] | None = None
        self.channels: dict[str, dict[str, Any]] = {}  # by topic
        self.subscriptions: dict[int, str] = {}  # our subscription id -> topic
        self.received: dict[str, list[tuple[int, bytes]]] = {}

    def _read(self, timeout: float) -> None:
        message = self.ws.recv(timeout=timeout)
        if isinstance(message, str):
            op = json.loads(message)
            if op["op"] == "serverInfo":
                self.server_info = op
            elif op["op"] == "advertise":
                for channel in op["channels"]:
                    self.channels[channel["topic"]] = channel
            elif op["op"] == "unadvertise":
                ids = set(op["channelIds"])
                self.channels = {t: c for t, c in self.channels.items() if c["id"] not in ids}
            return
        if message[0] == MESSAGE_DATA:
            sub, log_time = struct.unpack_from("<IQ", message, 1)
            topic = self.subscriptions.get(sub)
            if topic is not None:
                self.received.setdefault(topic, []).append((log_time, bytes(message[13:])))

    def read_until(self, done: Any, timeout: float = 30.0, what: str = "messages") -> None:
        deadline = time.monotonic() + timeout
        while not done():
            left = deadline - time.monotonic()
            if left <= 0:
                raise AssertionError(f"timed out waiting for {what}")
            try:
                self._read(min(left, 1.0))
            except TimeoutError:
                continue

    def subscribe(self, topic: str) -> None:
        sub = len(self.subscriptions) + 1
        self.subscriptions[sub] = topic
        request = {"id": sub, "channelId": self.channels[topic]["id"]}
        self.ws.send(json.dumps({"op": "subscribe", "subscriptions": [request]}))

    def decode(self, topic: str, payload: bytes) -> Any:
        """A message of ``topic`` by its advertised encoding and schema."""
        channel = self.channels[topic]
        if channel["encoding"] == "json":
            return json.loads(payload)
        assert channel["encoding"] == "protobuf" and channel["schemaEncoding"] == "protobuf"
        schema = base64.b64decode(channel["schema"])
        return decode(channel["schemaName"], schema, payload)

    def newest(self, topic: str, timeout: float = 30.0) -> Any:
        """The next message of a subscribed topic, decoded."""
        before = len(self.received.get(topic, []))
        self.read_until(lambda: len(self.received.get(topic, [])) > before, timeout, topic)
        return self.decode(topic, self.received[topic][-1][1])


def test_foxglove_client_sees_channels_pose_map_and_field_as_the_server_does(system):
    fox = free_port()
    system.env["ISPACE_SERVER_FOXGLOVE_PORT"] = str(fox)
    system.start_all()
    up = system.upload()
    assert up.status_code == 200, up.text
    url = f"ws://127.0.0.1:{fox}/?token={system.token}"  # the URL a Foxglove app is given
    offered = [Subprotocol(name) for name in SUBPROTOCOLS]
    with connect(url, subprotocols=offered, proxy=None, open_timeout=10) as ws:
        client = ProtocolClient(ws)
        assert client.ws.subprotocol in SUBPROTOCOLS
        schemas = {
            "/camera": "foxglove.CompressedImage",
            "/map": "foxglove.Grid",
            "/tf": "foxglove.FrameTransform",
            "/status": "ispace.Status",
            "/ugv/ugv1/pose": "foxglove.PoseInFrame",
            "/ugv/ugv1/true_pose": "foxglove.PoseInFrame",
            "/ugv/ugv1/field": "foxglove.Grid",
            "/ugv/ugv1/ideal_path": "foxglove.PosesInFrame",
            "/ugv/ugv1/reference": "foxglove.SceneUpdate",
            "/ugv/ugv1/command": "ispace.Command",
            "/ugv/ugv1/delays": "ispace.Delays",
        }
        client.read_until(lambda: set(schemas) <= set(client.channels), what="the channels")
        assert client.server_info is not None
        assert {t: client.channels[t]["schemaName"] for t in schemas} == schemas
        assert client.channels["/ugv/ugv1/command"]["encoding"] == "json"
        assert json.loads(client.channels["/ugv/ugv1/command"]["schema"])["properties"]["gain"]

        # A pose: the UGV stands still before it has a goal, so the server's status and
        # the message show the same estimate.
        client.subscribe("/ugv/ugv1/pose")
        pose = client.newest("/ugv/ugv1/pose")
        status = system.status()["pose"]
        assert pose.frame_id == "world"
        assert pose.pose.position.x == pytest.approx(status["x"], abs=0.01)
        assert pose.pose.position.y == pytest.approx(status["y"], abs=0.01)
        assert yaw(pose.pose.orientation) == pytest.approx(status["theta"], abs=0.05)

        # The map: the workspace's grid, with the uploaded image's obstacles.
        workspace = system.http.get("/api/workspace", headers=system.auth).json()
        client.subscribe("/map")
        grid = client.newest("/map")
        cells = grid_cells(grid)
        assert grid.frame_id == "world"
        assert grid.column_count == workspace["width_px"]
        assert cells["obstacle"].shape == (workspace["height_px"], workspace["width_px"])
        assert grid.cell_size.x == pytest.approx(workspace["resolution_m"])
        assert cells["obstacle"].mean() == pytest.approx(up.json()["obstacle_fraction"])
        assert 1 - cells["blocked"].mean() == pytest.approx(up.json()["free_fraction"])

        # The field of a goal: ln u is 0 (u = 1) at the goal's cell and below elsewhere.
        client.subscribe("/ugv/ugv1/field")
        goal = system.set_goal()
        wait_for(lambda: system.status()["state"] != "planning", 30, "the plan")
        field = grid_cells(client.newest("/ugv/ugv1/field"))
        res = grid.cell_size.x
        gx, gy = goal["goal"]["x"], goal["goal"]["y"]
        log_u = field["log_u"]
        row, col = int(gy / res), int(gx / res)
        assert np.nanmax(log_u) == pytest.approx(0.0, abs=1e-6)
        assert log_u[row - 1 : row + 2, col - 1 : col + 2].max() == pytest.approx(0, abs=1e-6)
        assert np.isnan(log_u).any()  # obstacles: u = 0
        speed = np.hypot(field["guidance_x"], field["guidance_y"])
        assert speed.max() == pytest.approx(1.0, abs=1e-3)


def test_a_web_page_or_a_peer_without_the_token_reads_nothing(system):
    """Any page open in a browser on the host read the camera and the true poses from
    the Foxglove port (63 JPEGs in 4 s with Origin: http://evil.example): the SDK checks
    nothing at its handshake. The gate in front of it refuses a foreign Origin (403),
    even with the token, and a missing or wrong token (401); the server's own origin,
    or a client with no Origin (the desktop app, a script), with the token, is served."""
    fox = free_port()
    system.env["ISPACE_SERVER_FOXGLOVE_PORT"] = str(fox)
    system.env["ISPACE_SERVER_FOXGLOVE_ORIGINS"] = "https://app.foxglove.dev"
    system.start_all()
    assert system.upload().status_code == 200
    offered = [Subprotocol(name) for name in SUBPROTOCOLS]
    base = f"ws://127.0.0.1:{fox}/"
    refusals = [
        (f"{base}?token={system.token}", "http://evil.example", 403),
        (f"{base}?token={system.token}", "null", 403),
        (base, "http://evil.example", 401),
        (base, None, 401),
        (f"{base}?token=wrong", None, 401),
    ]
    for url, origin, status in refusals:
        with pytest.raises(InvalidStatus) as refused:
            connect(url, origin=origin, subprotocols=offered, proxy=None, open_timeout=10)
        assert refused.value.response.status_code == status, (url, origin)
    served = [
        (f"{base}?token={system.token}", None, {}),
        (base, None, system.auth),
        (f"{base}?token={system.token}", f"http://127.0.0.1:{system.port}", {}),
        (f"{base}?token={system.token}", "https://app.foxglove.dev", {}),
    ]
    for url, origin, headers in served:
        with connect(
            url,
            origin=origin,
            additional_headers=headers,
            subprotocols=offered,
            proxy=None,
            open_timeout=10,
        ) as ws:
            client = ProtocolClient(ws)
            client.read_until(lambda c=client: "/camera" in c.channels, what="/camera")
            client.subscribe("/camera")
            assert client.newest("/camera").format == "jpeg"
    log = (system.tmp / "server.log").read_text()
    assert "refused a Foxglove viewer" in log and system.token not in log
