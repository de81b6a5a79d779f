"""GET /api/ugvs/{id}/live.png: the live obstacles and the cells they block, as a
transparent overlay, from a real runtime (in the app, through TestClient) that has been
shown camera frames with a mover drawn in."""

from __future__ import annotations

import time
from collections.abc import Callable, Iterator
from contextlib import ExitStack
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import numpy.typing as npt
import pytest
from fastapi.testclient import TestClient

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from server.app import create_app
from server.nav_states import NavigatorParams
from server.runtime import ServerRuntime
from server.settings import ServerSettings
from shared.wire import encode_frame
from tests.server.live_runtime import Outbox

TOKEN = "live-overlay-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
ROUTE = "/api/ugvs/{ugv_id}/live.png"
FPS = 15.0
MOVER_RC = (60, 200)  # (row, col) of the mover's centre in the first frame, px
MOVER_RADIUS_PX = 10
MOVER_STEP_PX = 3  # to the right, per frame


class LiveApp:
    """The app with its lifespan, and a camera that can draw a mover into its frames."""

    def __init__(self, client: TestClient) -> None:
        self.client = client
        self.scene = scene_by_name("several-boxes")
        self.camera = Camera(self.scene)
        self.source = self.runtime.new_camera_source()
        self.seq = 0
        self.t0 = time.time() - 10.0  # frames 1/15 s apart, all in the server's past

    @property
    def runtime(self) -> ServerRuntime:
        runtime: ServerRuntime = self.client.app.state.runtime  # type: ignore[attr-defined]
        return runtime

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        assert self.client.portal is not None
        return self.client.portal.call(fn, *args)

    def upload_and_connect(self, ugv_id: str = "ugv1") -> None:
        ok, png = cv2.imencode(".png", self.camera.empty_frame())
        assert ok
        r = self.client.put(
            "/api/workspace", content=png.tobytes(), headers={**AUTH, "Content-Type": "image/png"}
        )
        assert r.status_code == 200, r.text
        self.call(self.runtime.ugv_connected, ugv_id, Outbox())

    def show(self, mover_col: int | None = None) -> None:
        """A frame with the UGV at the scene's start and, with ``mover_col``, a dark
        disc (a person seen from above, say) centred at (MOVER_RC[0], mover_col)."""
        image = self.camera.frame(self.scene.start)
        if mover_col is not None:
            cv2.circle(image, (mover_col, MOVER_RC[0]), MOVER_RADIUS_PX, (25, 25, 25), -1)
        frame = encode_frame(self.seq, self.t0 + self.seq / FPS, self.camera.jpeg_of(image))
        self.seq += 1
        self.call(self.runtime.on_frame, frame, None, self.source)

    def overlay(self, ugv_id: str = "ugv1") -> npt.NDArray[np.uint8]:
        r = self.client.get(ROUTE.format(ugv_id=ugv_id), headers=AUTH)
        assert r.status_code == 200, r.text
        assert r.headers["content-type"] == "image/png"
        assert r.headers["cache-control"] == "no-store"
        image = cv2.imdecode(np.frombuffer(r.content, np.uint8), cv2.IMREAD_UNCHANGED)
        assert image is not None
        return np.asarray(image, dtype=np.uint8)


@pytest.fixture
def app(tmp_path: Path) -> Iterator[LiveApp]:
    with ExitStack() as stack:
        settings = ServerSettings(ISPACE_TOKEN=TOKEN, db_path=tmp_path / "runs.sqlite3")
        client = stack.enter_context(TestClient(create_app(settings)))
        yield LiveApp(client)


def refused(r: Any, status: int, error: str, *words: str) -> None:
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/json"
    body = r.json()
    assert set(body) == {"error", "detail"} and body["error"] == error, body
    for word in words:
        assert word in body["detail"], body


def test_the_overlay_shows_a_mover_red_its_blocked_cells_orange_and_nothing_else(
    app: LiveApp,
) -> None:
    app.upload_and_connect()
    app.show()
    empty = app.overlay()
    assert empty.shape == (240, 320, 4)  # the camera's size, RGBA
    assert not empty[..., 3].any()  # nothing live: transparent everywhere

    row, col = MOVER_RC
    for i in range(6):  # past the persistence rule, and long enough for a velocity
        col = MOVER_RC[1] + MOVER_STEP_PX * i
        app.show(col)
    image = app.overlay()
    assert image.shape == (240, 320, 4)
    b, g, r, a = (image[..., k].astype(int) for k in range(4))
    red = (r > 200) & (g < 80) & (b < 80) & (a >= 180)
    orange = (r > 200) & (g > 100) & (g < 180) & (b < 40) & (a > 60) & (a < 180)

    assert red[row, col]  # the mover itself, where it is now
    assert orange[row, col + MOVER_RADIUS_PX + 4]  # just ahead: the robot radius's growth
    assert orange[row - MOVER_RADIUS_PX - 4, col]
    # Every pixel is one of the three: red, orange or transparent.
    assert np.all(red | orange | (a == 0))
    # Far from the mover (and from the UGV, which is never a live obstacle), nothing.
    assert not a[:, :100].any() and not a[200:, :].any()
    sx, sy, _ = app.scene.start
    ugv_row, ugv_col = app.runtime.geometry.world_to_pixel(sx, sy)  # type: ignore[union-attr]
    assert a[int(ugv_row), int(ugv_col)] == 0

    # The overlay is what the status counts, and the mover is listed with its velocity.
    nav = app.runtime.link("ugv1").navigator
    assert nav.live_view is not None
    assert np.array_equal(red, nav.live_view.obstacles)
    assert np.array_equal(a > 0, nav.live_view.blocked | nav.live_view.obstacles)
    live = app.client.get("/api/ugvs/ugv1", headers=AUTH).json()["live"]
    assert live["obstacle_cells"] == int(red.sum()) > 0
    assert live["blocked_cells"] > live["obstacle_cells"]
    (mover,) = live["movers"]
    assert mover["vx"] > 0.3 and abs(mover["vy"]) < 0.2  # to the right, 0.56 m/s drawn
    x, y = app.runtime.geometry.pixel_to_world(row, col)  # type: ignore[union-attr]
    assert mover["x"] == pytest.approx(x, abs=0.05) and mover["y"] == pytest.approx(y, abs=0.05)


def test_an_unknown_ugv_is_a_404(app: LiveApp) -> None:
    refused(app.client.get(ROUTE.format(ugv_id="nobody"), headers=AUTH), 404, "unknown_ugv")
    app.upload_and_connect()
    app.show()
    refused(app.client.get(ROUTE.format(ugv_id="ugv2"), headers=AUTH), 404, "unknown_ugv")
    refused(app.client.get(ROUTE.format(ugv_id="no.dots"), headers=AUTH), 422, "invalid_request")


def test_no_view_before_a_frame_is_a_409_that_says_to_wait(app: LiveApp) -> None:
    app.upload_and_connect()  # the workspace is known, but no frame has been seen
    r = app.client.get(ROUTE.format(ugv_id="ugv1"), headers=AUTH)
    refused(r, 409, "not_ready", "no camera frame", "camera")
    app.show()
    assert app.overlay().shape == (240, 320, 4)


def test_with_the_live_world_off_it_is_a_404_that_says_so(app: LiveApp) -> None:
    app.upload_and_connect()
    app.show()
    app.runtime.link("ugv1").navigator.params = NavigatorParams(live=None)
    r = app.client.get(ROUTE.format(ugv_id="ugv1"), headers=AUTH)
    refused(r, 404, "not_found", "live world is off")


def test_it_needs_the_token_and_documents_what_it_returns(app: LiveApp) -> None:
    r = app.client.get(ROUTE.format(ugv_id="ugv1"))
    refused(r, 401, "unauthorized")
    assert r.headers["www-authenticate"] == "Bearer"
    doc = app.client.get("/openapi.json").json()
    op = doc["paths"]["/api/ugvs/{ugv_id}/live.png"]["get"]
    assert {int(code) for code in op["responses"]} == {200, 401, 404, 409, 422}
    assert "image/png" in op["responses"]["200"]["content"]
    assert op["security"] == [{"bearerToken": []}]
