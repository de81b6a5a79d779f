"""Every route, in process (the ASGI app with its lifespan, through TestClient), with
every refusal it documents. The UGV's socket is a stand-in that collects what the server
sends (as in live_runtime.py); camera frames go straight to the runtime, in the app's
own event loop. The WebSocket endpoints' refusals are here too.

``SHOWN`` lists, per operation, the statuses shown here; a test checks that it is what
the OpenAPI document promises, so a status documented later needs a test here."""

from __future__ import annotations

import asyncio
import csv
import io
import json
import math
import subprocess
import sys
import threading
import time
from collections.abc import Callable, Iterator
from concurrent.futures import Future, ThreadPoolExecutor
from contextlib import ExitStack, contextmanager
from pathlib import Path
from typing import Any

import cv2
import httpx
import numpy as np
import pytest
from fastapi.testclient import TestClient
from starlette.websockets import WebSocketDisconnect

from camera_sim.camera import Camera
from camera_sim.scenes import Scene, scene_by_name
from server.actions import SampleRecord
from server.api.arrows import field_arrows
from server.app import create_app
from server.errors import StoreUnavailable
from server.planning.hpf import HarmonicPlanner
from server.run_reader import SAMPLE_COLUMNS
from server.runtime import ServerRuntime, UGVLink
from server.settings import ServerSettings
from shared.errors import SolverFailed
from shared.wire import AckMsg, encode_frame
from tests.foxglove_decode import read_mcap
from tests.server.live_runtime import Outbox

TOKEN = "routes-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
PNG = {**AUTH, "Content-Type": "image/png"}
JSON = {**AUTH, "Content-Type": "application/json"}
UNAUTHORIZED = ("unauthorized", "Bearer")

# Per operation, the statuses this module shows (the test named in the comment).
SHOWN: dict[tuple[str, str], set[int]] = {
    ("GET", "/healthz"): {200},
    ("GET", "/metrics"): {200},
    ("GET", "/api/workspace"): {200, 401, 404},
    ("GET", "/api/ugvs"): {200, 401},
    # 400 undecodable, too many pixels, not the camera's size; 409 busy; 413 declared
    # and streamed; 415 wrong or no type; 422 not the workspace's aspect; 500 solver
    ("PUT", "/api/workspace"): {200, 400, 401, 409, 413, 415, 422, 500},
    ("GET", "/api/workspace/overlay/{layer}.png"): {200, 401, 404, 422},
    ("GET", "/api/workspace/edges.png"): {200, 401, 404},
    ("GET", "/api/workspace/field.png"): {200, 401, 404},
    # 404 unknown UGV or the live world off; 409 no frame compared yet (test_live_overlay)
    ("GET", "/api/ugvs/{ugv_id}/live.png"): {200, 401, 404, 409, 422},
    # 400 a body that is not text; 404 unknown UGV; 409 not ready, unreachable,
    # cancelled, workspace replaced; 422 id, body, off the map, in an obstacle; 500
    # solver; 429 past the goal rate; 503 store
    ("POST", "/api/ugvs/{ugv_id}/goal"): {202, 400, 401, 404, 409, 422, 429, 500, 503},
    ("DELETE", "/api/ugvs/{ugv_id}/goal"): {200, 401, 404, 422},
    ("GET", "/api/ugvs/{ugv_id}"): {200, 401, 404, 422},
    ("GET", "/api/ugvs/{ugv_id}/plan"): {200, 401, 404, 422},
    ("GET", "/api/runs"): {200, 401, 422, 503},
    # 409 another MCAP export under way
    ("GET", "/api/runs/{run_id}"): {200, 401, 404, 409, 422, 503},
}


class Server:
    """The app under test, and ways to drive its runtime in the app's event loop."""

    def __init__(self, client: TestClient, scene: Scene) -> None:
        self.client = client
        self.scene = scene
        self.camera = Camera(scene)
        self.seq = 0
        self.source = self.runtime.new_camera_source()
        self.links: dict[str, tuple[UGVLink, Outbox]] = {}

    @property
    def runtime(self) -> ServerRuntime:
        runtime: ServerRuntime = self.client.app.state.runtime  # type: ignore[attr-defined]
        return runtime

    def call(self, fn: Callable[..., Any], *args: Any) -> Any:
        """``fn(*args)`` in the app's event loop (awaited if it is a coroutine)."""
        assert self.client.portal is not None
        return self.client.portal.call(fn, *args)

    def workspace_png(self) -> bytes:
        return png_of(self.camera.frame(None))

    def upload(self, data: bytes | None = None) -> httpx.Response:
        data = self.workspace_png() if data is None else data
        return self.client.put("/api/workspace", content=data, headers=PNG)

    def show(self, x: float | None = None, y: float | None = None) -> None:
        """A camera frame with the UGV at (x, y), the scene's start by default."""
        sx, sy, theta = self.scene.start
        self.seq += 1
        jpeg = self.camera.jpeg((sx if x is None else x, sy if y is None else y, theta))
        frame = encode_frame(self.seq, time.time(), jpeg)
        self.call(self.runtime.on_frame, frame, None, self.source)

    def connect(self, ugv_id: str = "ugv1") -> Outbox:
        outbox = Outbox()
        link = self.call(self.runtime.ugv_connected, ugv_id, outbox)
        self.links[ugv_id] = (link, outbox)
        return outbox

    def in_step(self, ugv_id: str = "ugv1") -> None:
        """The UGV accepts the newest command: its clock is synced, so it is steered."""
        link, outbox = self.links[ugv_id]
        seq = json.loads(outbox.sent[-1])["seq"]
        t = time.time()
        ack = AckMsg(seq=seq, t_recv=t, t_apply=t, accepted=True, verdict="accepted", age_s=0.05)
        self.call(self.runtime.on_ack, link, ack)

    def seen(self, ugv_id: str = "ugv1") -> Outbox:
        """An uploaded workspace and a connected UGV that the camera has seen."""
        assert self.upload().status_code == 200
        outbox = self.connect(ugv_id)
        self.show()
        return outbox

    def goal(self, x: float, y: float, ugv_id: str = "ugv1") -> httpx.Response:
        return self.client.post(f"/api/ugvs/{ugv_id}/goal", json={"x": x, "y": y}, headers=AUTH)

    def navigating(self, seen: bool = False) -> dict[str, Any]:
        if not seen:
            self.seen()
        r = self.goal(*self.scene.goal_xy)
        assert r.status_code == 202, r.text
        body: dict[str, Any] = r.json()
        return body


def png_of(image: np.ndarray) -> bytes:
    ok, data = cv2.imencode(".png", image)
    assert ok
    return data.tobytes()


@pytest.fixture
def make_server(tmp_path: Path) -> Iterator[Callable[..., Server]]:
    with ExitStack() as stack:
        count = iter(range(100))

        def make(scene: str = "several-boxes", **settings: Any) -> Server:
            db = tmp_path / f"runs{next(count)}.sqlite3"
            app = create_app(ServerSettings(ISPACE_TOKEN=TOKEN, db_path=db, **settings))
            client = stack.enter_context(TestClient(app))  # `with`: the lifespan runs
            return Server(client, scene_by_name(scene))

        yield make


@pytest.fixture
def server(make_server: Callable[..., Server]) -> Server:
    return make_server()


def refused(r: httpx.Response, status: int, error: str, *words: str) -> dict[str, Any]:
    """The response is the error body with ``status`` and ``error``, its detail saying
    each of ``words``."""
    assert r.status_code == status, r.text
    assert r.headers["content-type"] == "application/json"
    body: dict[str, Any] = r.json()
    assert set(body) == {"error", "detail"} and body["error"] == error, body
    for word in words:
        assert word in body["detail"], body
    return body


def canonical(value: Any) -> str:
    """JSON text that tells 1 from 1.0 (== does not)."""
    return json.dumps(json.loads(json.dumps(value)), sort_keys=True)


@contextmanager
def held(monkeypatch: pytest.MonkeyPatch, owner: Any, name: str) -> Iterator[threading.Event]:
    """While inside, a call of ``owner.name`` (run in a worker thread by the runtime)
    waits until the block ends; the event yielded is set once one is waiting."""
    waiting, release = threading.Event(), threading.Event()
    original = getattr(owner, name)

    def wrapper(*args: Any, **kwargs: Any) -> Any:
        waiting.set()
        release.wait(10)
        return original(*args, **kwargs)

    monkeypatch.setattr(owner, name, wrapper)
    try:
        yield waiting
    finally:
        release.set()


@pytest.fixture
def background() -> Iterator[Callable[..., Future[httpx.Response]]]:
    with ThreadPoolExecutor(2) as pool:

        def submit(fn: Callable[..., httpx.Response], *args: Any, **kw: Any) -> Any:
            return pool.submit(fn, *args, **kw)

        yield submit


# -- the document -----------------------------------------------------------------


def test_the_statuses_shown_here_are_the_documented_ones(server: Server) -> None:
    paths = server.client.get("/openapi.json").json()["paths"]
    documented = {
        (method.upper(), path): {int(code) for code in op["responses"]}
        for path, operations in paths.items()
        for method, op in operations.items()
    }
    assert documented == SHOWN


def test_the_document_shows_each_route_s_real_shape(server: Server) -> None:
    doc = server.client.get("/openapi.json").json()

    def schema(path: str, method: str, status: str = "200") -> dict[str, Any]:
        content = doc["paths"][path][method]["responses"][status]["content"]
        found: dict[str, Any] = content["application/json"]["schema"]
        return found

    names = {
        ("/api/workspace", "get"): "WorkspaceInfo",
        ("/api/workspace", "put"): "UploadSummary",
        ("/api/ugvs/{ugv_id}", "get"): "UGVStatus",
        ("/api/ugvs/{ugv_id}/goal", "delete"): "UGVStatus",
        ("/api/ugvs/{ugv_id}/plan", "get"): "Plan",
        ("/api/runs/{run_id}", "get"): "RunDetail",
        ("/healthz", "get"): "Health",
    }
    for (path, method), name in names.items():
        assert schema(path, method)["$ref"] == f"#/components/schemas/{name}"
    assert schema("/api/ugvs/{ugv_id}/goal", "post", "202")["$ref"].endswith("/GoalAccepted")
    assert schema("/api/runs", "get")["items"]["$ref"].endswith("/RunSummary")
    ugv_id = doc["paths"]["/api/ugvs/{ugv_id}"]["get"]["parameters"][0]["schema"]
    assert ugv_id["pattern"] == "^[A-Za-z0-9_-]{1,32}$"
    assert server.client.get("/docs").status_code == 200


def test_the_document_bounds_a_goal_by_the_map(make_server: Callable[..., Server]) -> None:
    """The workspace's extent is the server's setting, so the document can state where a
    goal can be: on the map, at least the UGV's radius and margin (0.13 m) from its edge
    (schemathesis holds it to that). The points the document allows have a free cell
    on an empty map (tests/server/vision/test_obstacles.py)."""
    server = make_server(workspace_width_m=5.0, workspace_height_m=2.5)
    goal = server.client.get("/openapi.json").json()["components"]["schemas"]["GoalIn"]
    for axis, size in (("x", 5.0), ("y", 2.5)):
        bounds = goal["properties"][axis]["minimum"], goal["properties"][axis]["maximum"]
        assert bounds == pytest.approx((0.13, size - 0.13))


def test_the_document_states_the_smallest_workspace_image(server: Server) -> None:
    put = server.client.get("/openapi.json").json()["paths"]["/api/workspace"]["put"]
    assert "at least 80 x 60 px" in put["requestBody"]["description"]
    assert "at least 80 x 60 px" in put["responses"]["422"]["description"]
    assert "the camera's frame size" in put["responses"]["400"]["description"]


# -- open routes --------------------------------------------------------------------


def test_health_metrics_and_the_dashboard_are_open(server: Server) -> None:
    assert server.client.get("/healthz").json() == {"status": "ok"}
    metrics = server.client.get("/metrics")
    assert metrics.status_code == 200 and "ispace_frames_total" in metrics.text
    assert metrics.headers["content-type"].startswith("text/plain")
    page = server.client.get("/")
    assert page.status_code == 200 and page.headers["content-type"].startswith("text/html")
    assert server.client.get("/static/app.js").status_code == 200


def test_unknown_paths_and_methods(server: Server) -> None:
    refused(server.client.get("/api/nope", headers=AUTH), 404, "not_found")
    r = server.client.post("/api/workspace", headers=AUTH)
    refused(r, 405, "method_not_allowed")
    assert r.headers["allow"] == "GET, PUT"


# -- the token ----------------------------------------------------------------------


@pytest.mark.parametrize(
    ("method", "path"),
    [
        (method, path.replace("{ugv_id}", "ugv1").replace("{run_id}", "1"))
        for method, path in SHOWN
        if path.startswith("/api/")
    ],
)
def test_every_api_operation_needs_the_token(server: Server, method: str, path: str) -> None:
    path = path.replace("{layer}", "edges")
    for headers in ({}, {"Authorization": "Bearer wrong"}, {"Authorization": f"Basic {TOKEN}"}):
        r = server.client.request(method, path, headers=headers)
        refused(r, 401, *UNAUTHORIZED)
        assert r.headers["www-authenticate"] == "Bearer"


def test_a_body_is_not_read_before_the_token_is_checked(server: Server) -> None:
    """FastAPI parses a JSON body before the route's dependencies: without the token,
    a broken body is still a 401, not a 422 or 400 that tells what the route takes."""
    for body in (b"not json", b'{"x": "\xff", "y": 1}'):
        r = server.client.post(
            "/api/ugvs/ugv1/goal", content=body, headers={"Content-Type": "application/json"}
        )
        refused(r, 401, *UNAUTHORIZED)


# -- the workspace ------------------------------------------------------------------


def test_no_workspace_yet(server: Server) -> None:
    no = "no workspace yet"
    refused(server.client.get("/api/workspace", headers=AUTH), 404, "not_found", no)
    for path in ("edges.png", "field.png", "overlay/edges.png", "overlay/obstacles.png"):
        refused(server.client.get(f"/api/workspace/{path}", headers=AUTH), 404, "not_found", no)


def test_upload_then_read_the_workspace_and_its_images(server: Server) -> None:
    r = server.upload()
    assert r.status_code == 200, r.text
    summary = r.json()
    assert set(summary) == {
        "width_px", "height_px", "resolution_m", "obstacle_fraction", "free_fraction"
    }  # fmt: skip
    assert (summary["width_px"], summary["height_px"]) == (320, 240)
    assert 0 < summary["obstacle_fraction"] < summary["free_fraction"] < 1
    info = server.client.get("/api/workspace", headers=AUTH).json()
    assert info == {
        "version": 1,
        "width_px": 320,
        "height_px": 240,
        "resolution_m": 0.0125,
        "size_m": [4.0, 3.0],
        "uploaded": True,
        "has_map": True,
    }
    assert canonical(info) == canonical(server.runtime.workspace_info().model_dump())
    for path, shape in [
        ("edges.png", (240, 320)),
        ("overlay/edges.png", (240, 320, 4)),
        ("overlay/obstacles.png", (240, 320, 4)),
        ("field.png", (720, 960, 3)),
    ]:
        image = server.client.get(f"/api/workspace/{path}", headers=AUTH)
        assert image.status_code == 200 and image.headers["content-type"] == "image/png"
        decoded = cv2.imdecode(np.frombuffer(image.content, np.uint8), cv2.IMREAD_UNCHANGED)
        assert decoded.shape == shape, path
    r = server.client.get("/api/workspace/overlay/nope.png", headers=AUTH)
    refused(r, 422, "invalid_request", "layer")
    assert server.upload().status_code == 200
    assert server.client.get("/api/workspace", headers=AUTH).json()["version"] == 2


def test_upload_refuses_what_is_not_an_image_of_the_workspace(server: Server) -> None:
    refused(server.upload(b"not an image"), 400, "bad_image")
    huge = png_of(np.zeros((1500, 2000, 3), np.uint8))
    refused(server.upload(huge), 400, "bad_image", "2000x1500 px", "MAX_WORKSPACE_PIXELS")
    tiny = png_of(np.zeros((2, 2, 3), np.uint8))
    refused(server.upload(tiny), 422, "invalid_parameter", "2x2 px")
    # With the camera live, an image of another size than its frames is not its view.
    server.show()
    big = cv2.resize(server.camera.frame(None), (640, 480))
    refused(server.upload(png_of(big)), 400, "bad_image", "320x240", "640x480")
    # and what was refused left nothing behind: the map is the camera's first frame's
    assert server.client.get("/api/workspace", headers=AUTH).json()["uploaded"] is False


def test_upload_refuses_an_image_too_coarse_to_plan_on(server: Server) -> None:
    """A pixel must be at most half the UGV's radius (5 cm): coarser, the camera cannot
    find the UGV and the obstacles' margin is lost. 1 x 1 and 4 x 3 px are refused
    with the smallest size; 80 x 60 px, the smallest, is a workspace."""
    for width, height in [(1, 1), (4, 3), (40, 30), (79, 59)]:
        tiny = png_of(np.full((height, width, 3), 235, np.uint8))
        refused(server.upload(tiny), 422, "invalid_parameter", f"{width}x{height} px", "80 x 60 px")
    smallest = cv2.resize(server.camera.frame(None), (80, 60), interpolation=cv2.INTER_AREA)
    r = server.upload(png_of(smallest))
    assert r.status_code == 200, r.text
    assert (r.json()["width_px"], r.json()["height_px"]) == (80, 60)


def test_upload_refuses_other_media_types(server: Server) -> None:
    png = server.workspace_png()
    r = server.client.put(
        "/api/workspace", content=png, headers={**AUTH, "Content-Type": "text/plain"}
    )
    refused(r, 415, "unsupported_media_type", "text/plain", "image/png")
    r = server.client.put("/api/workspace", content=png, headers=AUTH)
    refused(r, 415, "unsupported_media_type", "missing")


def test_upload_refuses_a_body_over_the_limit(make_server: Callable[..., Server]) -> None:
    server = make_server(max_upload_bytes=1000)
    r = server.upload(b"x" * 2000)
    refused(r, 413, "too_large", "2000 bytes", "1000-byte limit")
    # without a Content-Length (chunked), it is cut off as it streams in
    chunks = iter([b"x" * 600, b"x" * 600])
    r = server.client.put("/api/workspace", content=chunks, headers=PNG)
    refused(r, 413, "too_large", "1000-byte limit")


def test_upload_while_another_is_processed(
    server: Server, monkeypatch: pytest.MonkeyPatch, background: Callable[..., Any]
) -> None:
    import server.runtime as runtime_module

    with held(monkeypatch, runtime_module, "build_obstacle_map") as waiting:
        first = background(server.upload)
        assert waiting.wait(10)
        refused(server.upload(), 409, "workspace_busy", "when it is done")
    assert first.result(10).status_code == 200
    assert server.upload().status_code == 200  # and then it is taken


def test_upload_when_the_solver_fails(server: Server, monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*args: Any) -> None:
        raise SolverFailed("the factorization failed")

    monkeypatch.setattr("server.runtime.HarmonicPlanner", fail)
    refused(server.upload(), 500, "solver_failed", "factorization")
    refused(server.client.get("/api/workspace", headers=AUTH), 404, "not_found")


# -- UGVs and goals -----------------------------------------------------------------

BAD_IDS = ["ugv%C3%A9", "x" * 33, "ugv.1", "%20"]


@pytest.mark.parametrize("bad", BAD_IDS)
def test_every_ugv_route_refuses_a_bad_id(server: Server, bad: str) -> None:
    for method, path in [
        ("GET", f"/api/ugvs/{bad}"),
        ("GET", f"/api/ugvs/{bad}/plan"),
        ("DELETE", f"/api/ugvs/{bad}/goal"),
        ("POST", f"/api/ugvs/{bad}/goal"),
    ]:
        r = server.client.request(method, path, headers=AUTH, json={"x": 1.0, "y": 1.0})
        refused(r, 422, "invalid_request", "ugv_id")


def test_a_ugv_that_never_connected(server: Server) -> None:
    assert server.upload().status_code == 200
    none = "no UGV 'ghost' has connected"
    refused(server.client.get("/api/ugvs/ghost", headers=AUTH), 404, "unknown_ugv", none)
    refused(server.client.get("/api/ugvs/ghost/plan", headers=AUTH), 404, "unknown_ugv", none)
    refused(server.client.delete("/api/ugvs/ghost/goal", headers=AUTH), 404, "unknown_ugv", none)
    refused(server.goal(1.0, 1.0, "ghost"), 404, "unknown_ugv", none)


def test_a_goal_before_the_camera_has_seen_the_ugv(server: Server) -> None:
    assert server.upload().status_code == 200
    server.connect()
    refused(server.goal(*server.scene.goal_xy), 409, "not_ready", "not been seen")
    status = server.client.get("/api/ugvs/ugv1", headers=AUTH).json()
    assert status["state"] == "idle" and status["pose"] is None and status["connected"]


def test_goal_bodies_that_are_refused(server: Server) -> None:
    server.seen()
    url = "/api/ugvs/ugv1/goal"
    post = server.client.post
    for body, words in [
        ({"x": 1.0}, ["y: Field required"]),
        ({"x": "1.5", "y": 1.0}, ["x: Input should be a valid number"]),
        ({"x": True, "y": 1.0}, ["x: Input should be a valid number"]),
        ({"x": 1.0, "y": 1.0, "z": 0}, ["z: Extra inputs are not permitted"]),
        ({"x": 1e9, "y": 1.0}, ["x: Input should be less than or equal to 10000"]),
        ([1.0, 1.0], ["body: Input should be a valid dictionary"]),
    ]:
        refused(post(url, json=body, headers=AUTH), 422, "invalid_request", *words)
    for text in ('{"x": NaN, "y": 1}', '{"x": Infinity, "y": 1}'):
        r = post(url, content=text, headers=JSON)
        refused(r, 422, "invalid_request", "x: Input should be a finite number")
    refused(post(url, headers=AUTH), 422, "invalid_request", "body: Field required")
    refused(
        post(url, content=b"x=1", headers={**AUTH, "Content-Type": "text/plain"}),
        422,
        "invalid_request",
    )
    # Not JSON: what is wrong, and where, in words a person can act on.
    r = post(url, content=b"not json", headers=JSON)
    refused(r, 422, "invalid_request")
    assert r.json()["detail"] == "the body is not valid JSON: Expecting value at line 1 column 1"
    r = post(url, content=b'{"x": 1.0,\n "y": }', headers=JSON)
    assert r.json()["detail"] == "the body is not valid JSON: Expecting value at line 2 column 7"
    # Not text at all: FastAPI's own 400, in the same shape.
    r = post(url, content=b'{"x": "\xff", "y": 1}', headers=JSON)
    refused(r, 400, "bad_request", "parsing the body")
    assert server.client.get("/api/ugvs/ugv1", headers=AUTH).json()["state"] == "idle"


def test_goals_off_the_map_or_in_an_obstacle(server: Server) -> None:
    server.seen()
    refused(server.goal(99.0, 99.0), 422, "goal_out_of_bounds")
    refused(server.goal(-0.5, 1.0), 422, "goal_out_of_bounds")
    box = server.scene.shapes[1]  # a box's centre
    refused(server.goal(box.x, box.y), 422, "goal_occupied")  # type: ignore[union-attr]
    status = server.client.get("/api/ugvs/ugv1", headers=AUTH).json()
    assert status["state"] == "idle" and status["run_id"] is None


def test_a_goal_on_the_edge_of_the_map_is_on_it(server: Server) -> None:
    """The corners (0, 0) and (4, 3) are on the 4 x 3 m map: they are refused as too near
    its edge for the UGV's centre (a wall to the planner), never as off the map."""
    server.seen()
    for x, y in [(0.0, 0.0), (4.0, 3.0), (4.0, 0.0), (0.0, 3.0)]:
        refused(server.goal(x, y), 422, "goal_occupied", "edge of the map")
    refused(server.goal(4.0 + 1e-9, 1.0), 422, "goal_out_of_bounds")
    assert server.client.get("/api/ugvs/ugv1", headers=AUTH).json()["run_id"] is None


def test_a_goal_walled_off_from_the_ugv(make_server: Callable[..., Server]) -> None:
    server = make_server("barrier")
    server.seen()
    refused(server.goal(*server.scene.goal_xy), 409, "goal_unreachable")
    assert server.client.get("/api/ugvs/ugv1", headers=AUTH).json()["state"] == "unreachable"


def test_a_goal_is_accepted_and_the_ugv_drives(server: Server) -> None:
    outbox = server.seen()
    r = server.goal(*server.scene.goal_xy)
    assert r.status_code == 202, r.text
    accepted = r.json()
    assert set(accepted) == {"run_id", "state", "goal", "path_length_m", "path_points"}
    assert accepted["state"] == "navigating" and accepted["run_id"] == 1
    assert accepted["goal"] == {"x": 3.7, "y": 2.0}
    assert accepted["path_length_m"] > 3.0 and accepted["path_points"] > 100
    server.show()
    assert any('"type":"cmd"' in m.replace(" ", "") for m in outbox.sent)
    # the status is the runtime's own dictionary, every field and number as it is
    r = server.client.get("/api/ugvs/ugv1", headers=AUTH)
    assert r.status_code == 200
    status = r.json()
    assert canonical(status) == canonical(server.runtime.ugv_status("ugv1").model_dump())
    assert status["id"] == "ugv1" and status["state"] == "navigating" and status["run_id"] == 1
    assert status["pose"] is not None and status["goal"] == {"x": 3.7, "y": 2.0}


def test_the_plan_its_path_and_arrows(server: Server) -> None:
    server.seen()
    refused(server.client.get("/api/ugvs/ugv1/plan", headers=AUTH), 404, "not_found", "set a goal")
    server.navigating(seen=True)
    r = server.client.get("/api/ugvs/ugv1/plan", headers=AUTH)
    assert r.status_code == 200, r.text
    plan = r.json()
    assert set(plan) == {"version", "planner", "goal", "path", "arrows"}
    assert plan["planner"] == "HarmonicPlan" and plan["version"] == 1
    assert plan["goal"] == pytest.approx({"x": 3.7, "y": 2.0}, abs=0.01)  # its cell's centre
    assert len(plan["path"]) > 100 and all(len(p) == 2 for p in plan["path"])
    assert plan["arrows"] == arrows_as_they_were(server, 12)
    assert len(plan["arrows"]) > 200
    for dx_dy in (a[2:] for a in plan["arrows"]):
        assert math.hypot(*dx_dy) == pytest.approx(1.0, abs=2e-3)
    fine = server.client.get("/api/ugvs/ugv1/plan?step=4", headers=AUTH).json()
    assert fine["arrows"] == arrows_as_they_were(server, 4)
    for step in ("3", "65", "x"):
        r = server.client.get(f"/api/ugvs/ugv1/plan?step={step}", headers=AUTH)
        refused(r, 422, "invalid_request", "step")


def arrows_as_they_were(server: Server, step: int) -> list[list[float]]:
    """The plan route's arrows as it computed them before they were sampled in one
    place (server.api.arrows), loop for loop."""
    geo = server.runtime.geometry
    assert geo is not None
    directions = server.runtime.link("ugv1").navigator.plan.field.directions  # type: ignore[union-attr]
    arrows = []
    for r in range(step // 2, geo.height, step):
        for c in range(step // 2, geo.width, step):
            dr, dc = directions[r, c]
            if dr or dc:
                x, y = geo.pixel_to_world(r, c)
                arrows.append([round(x, 3), round(y, 3), round(float(dc), 3), round(float(-dr), 3)])
    return json.loads(json.dumps(arrows))  # type: ignore[no-any-return]


def test_the_field_image_shows_the_plan(server: Server) -> None:
    server.seen()
    before = server.client.get("/api/workspace/field.png", headers=AUTH).content
    server.navigating(seen=True)
    after = server.client.get("/api/workspace/field.png", headers=AUTH)
    assert after.status_code == 200 and after.content != before
    link = server.runtime.link("ugv1")
    assert len(field_arrows(link.navigator.plan)) == len(arrows_as_they_were(server, 12))


def test_stop_cancels_the_goal(server: Server) -> None:
    server.navigating()
    r = server.client.delete("/api/ugvs/ugv1/goal", headers=AUTH)
    assert r.status_code == 200, r.text
    status = r.json()
    assert status["state"] == "idle" and status["run_id"] is None
    assert canonical(status) == canonical(server.runtime.ugv_status("ugv1").model_dump())
    # stopping a UGV that has no goal is no error
    assert server.client.delete("/api/ugvs/ugv1/goal", headers=AUTH).json()["state"] == "idle"


def test_a_goal_cancelled_while_it_is_planned(
    server: Server, monkeypatch: pytest.MonkeyPatch, background: Callable[..., Any]
) -> None:
    server.seen()
    with held(monkeypatch, HarmonicPlanner, "plan") as planning:
        goal = background(server.goal, *server.scene.goal_xy)
        assert planning.wait(10)
        assert server.client.delete("/api/ugvs/ugv1/goal", headers=AUTH).status_code == 200
    refused(goal.result(10), 409, "goal_cancelled", "cancelled while it was being planned")


def test_a_goal_whose_map_is_replaced_while_it_is_planned(
    server: Server, monkeypatch: pytest.MonkeyPatch, background: Callable[..., Any]
) -> None:
    server.seen()
    with held(monkeypatch, HarmonicPlanner, "plan") as planning:
        goal = background(server.goal, *server.scene.goal_xy)
        assert planning.wait(10)
        assert server.upload().status_code == 200
    refused(goal.result(10), 409, "workspace_replaced", "set the goal again")


def test_a_goal_when_the_solver_fails(server: Server, monkeypatch: pytest.MonkeyPatch) -> None:
    server.seen()

    def fail(*args: Any) -> None:
        raise SolverFailed("the field could not be solved")

    monkeypatch.setattr(HarmonicPlanner, "plan", fail)
    refused(server.goal(*server.scene.goal_xy), 500, "solver_failed", "could not be solved")


def test_a_goal_when_the_store_fails(server: Server, monkeypatch: pytest.MonkeyPatch) -> None:
    server.seen()

    def fail(*args: Any) -> None:
        raise StoreUnavailable("cannot start a run in the run store x: disk I/O error")

    monkeypatch.setattr(server.runtime.store, "start_run", fail)
    refused(server.goal(*server.scene.goal_xy), 503, "store_unavailable", "disk I/O error")
    # a run that is not stored is not driven
    assert server.client.get("/api/ugvs/ugv1", headers=AUTH).json()["state"] == "idle"


# -- runs ---------------------------------------------------------------------------


def test_runs_listed_and_read_as_json_and_csv(server: Server) -> None:
    assert server.client.get("/api/runs", headers=AUTH).json() == []
    refused(server.client.get("/api/runs/1", headers=AUTH), 404, "not_found", "no run 1")
    accepted = server.navigating()
    for _ in range(3):
        server.show()
    server.client.delete("/api/ugvs/ugv1/goal", headers=AUTH)
    server.call(server.runtime.finish_runs, True)
    runs = server.client.get("/api/runs", headers=AUTH)
    assert runs.status_code == 200
    (row,) = runs.json()
    assert canonical(runs.json()) == canonical(server.runtime.store.runs())
    assert row["run_id"] == accepted["run_id"] and row["ugv_id"] == "ugv1"
    assert row["end_state"] == "cancelled" and row["samples"] >= 1
    run = server.client.get(f"/api/runs/{row['run_id']}", headers=AUTH)
    assert run.status_code == 200
    assert canonical(run.json()) == canonical(server.runtime.store.run(row["run_id"]))
    assert len(run.json()["samples"]) == row["samples"]
    as_csv = server.client.get(f"/api/runs/{row['run_id']}?format=csv", headers=AUTH)
    assert as_csv.status_code == 200 and as_csv.headers["content-type"].startswith("text/csv")
    table = list(csv.reader(io.StringIO(as_csv.text)))
    assert tuple(table[0]) == SAMPLE_COLUMNS and len(table) == row["samples"] + 1
    for bad, words in [
        ("0", ["run_id"]),
        (str(2**63), ["run_id"]),
        ("x", ["run_id"]),
        (f"{row['run_id']}?format=xml", ["format"]),
    ]:
        refused(server.client.get(f"/api/runs/{bad}", headers=AUTH), 422, "invalid_request", *words)


def test_a_run_read_as_mcap_holds_its_samples_plan_map_and_frames(
    make_server: Callable[..., Server],
) -> None:
    server = make_server(record_frames_hz=30.0)
    refused(
        server.client.get("/api/runs/1?format=mcap", headers=AUTH), 404, "not_found", "no run 1"
    )
    accepted = server.navigating()
    server.show()
    server.in_step()
    for k in range(4):
        server.show(server.scene.start[0] + 0.01 * k)
    server.client.delete("/api/ugvs/ugv1/goal", headers=AUTH)
    server.call(server.runtime.finish_runs, True)
    run_id = accepted["run_id"]
    r = server.client.get(f"/api/runs/{run_id}?format=mcap", headers=AUTH)
    assert r.status_code == 200, r.text
    assert r.headers["content-type"] == "application/x-mcap"
    assert f"run-{run_id}.mcap" in r.headers["content-disposition"]
    topics = read_mcap(r.content)
    samples = server.runtime.store.samples(run_id)
    assert samples and len(topics["/ugv/ugv1/command"]) == len(samples)
    poses = [m.pose.position for _, _, m in topics["/ugv/ugv1/pose"]]
    assert [(p.x, p.y) for p in poses] == [
        (s["est_x"], s["est_y"]) for s in samples if s["est_x"] is not None
    ]
    # The reference point each step steered to is stored and recorded; the first step,
    # before the UGV had accepted a command, held it still and steered to nothing.
    steered = [s for s in samples if s["state"] == "navigating" and s["seq"] > samples[0]["seq"]]
    assert steered and all(s["ref_x"] is not None for s in steered)
    ((_, _, path),) = topics["/ugv/ugv1/ideal_path"]
    end = path.poses[-1].position
    assert len(path.poses) > 1 and math.dist((end.x, end.y), server.scene.goal_xy) < 0.05
    ((_, _, grid),) = topics["/map"]
    workspace = server.client.get("/api/workspace", headers=AUTH).json()
    assert grid.column_count == workspace["width_px"]
    assert len(topics["/camera"]) >= 1  # frames were recorded while the run went on


def test_runs_are_listed_a_page_at_a_time(server: Server) -> None:
    """GET /api/runs listed every run (5000 goals: 5000 runs in one reply)."""
    store = server.runtime.store
    ids = [store.start_run("ugv1" if k % 3 else "ugv2", (1.0, 1.0), None) for k in range(105)]
    newest = ids[::-1]
    first = server.client.get("/api/runs", headers=AUTH)
    assert first.status_code == 200
    assert [r["run_id"] for r in first.json()] == newest[:100]  # 100 by default
    link = first.headers["link"]
    assert link == f'</api/runs?limit=100&before={newest[99]}>; rel="next"'
    rest = server.client.get(link[1 : link.index(">")], headers=AUTH)
    assert [r["run_id"] for r in rest.json()] == newest[100:]
    assert "link" not in rest.headers  # the last page
    theirs = server.client.get("/api/runs?limit=3&ugv_id=ugv2", headers=AUTH)
    assert [r["run_id"] for r in theirs.json()] == [i for i in newest if (i - 1) % 3 == 0][:3]
    assert "ugv_id=ugv2" in theirs.headers["link"]
    for bad, words in [
        ("limit=0", ["limit"]),
        ("limit=1001", ["limit"]),
        ("before=0", ["before"]),
        (f"before={2**63}", ["before"]),
        ("ugv_id=no%20such", ["ugv_id"]),
    ]:
        refused(server.client.get(f"/api/runs?{bad}", headers=AUTH), 422, "invalid_request", *words)


def test_a_run_is_streamed_in_every_format(server: Server) -> None:
    store = server.runtime.store
    run_id = store.start_run("ugv1", (1.0, 1.0), None)
    for k in range(1500):
        store.add_sample(
            SampleRecord(
                run_id, 1.0 + k, k, 1.0 + k, 0.5, 0.5, 0.0, 0.1, 0.0, 1.0, "navigating", None
            )
        )
    store.end_run(run_id, "arrived", {})
    whole = store.run(run_id)
    for format in ("json", "csv", "mcap"):
        r = server.client.get(f"/api/runs/{run_id}?format={format}", headers=AUTH)
        assert r.status_code == 200 and "content-length" not in r.headers  # sent as made
    as_json = server.client.get(f"/api/runs/{run_id}", headers=AUTH)
    assert as_json.headers["content-type"] == "application/json"
    assert as_json.content == json.dumps(whole, separators=(",", ":")).encode()
    table = list(
        csv.reader(
            io.StringIO(server.client.get(f"/api/runs/{run_id}?format=csv", headers=AUTH).text)
        )
    )
    assert len(table) == 1501 and table[-1][1] == "1500.0"


def fake_export(monkeypatch: pytest.MonkeyPatch, script: str) -> None:
    """Every run exported by a child process, which runs ``script`` (Python)."""
    import server.api.runs as runs_api

    monkeypatch.setattr(runs_api, "IN_PROCESS_STEPS", dict.fromkeys(("json", "csv", "mcap"), 0))
    monkeypatch.setattr(runs_api, "export_argv", lambda *args: [sys.executable, "-c", script])


def test_one_long_export_at_a_time(server: Server, monkeypatch: pytest.MonkeyPatch) -> None:
    """The MCAP export of a 1M-step run took 112 s and 1.5 GB: two at once, twice that."""
    store = server.runtime.store
    run_id = store.start_run("ugv1", (1.0, 1.0), None)
    store.add_sample(SampleRecord(run_id, 1.0, 1, 1.0, 0.5, 0.5, 0.0, 0.1, 0.0, 1.0, "x", None))
    fake_export(monkeypatch, "import sys; sys.stdout.buffer.write(b'exported')")
    slot = server.runtime.export_slot
    assert slot.acquire(blocking=False)  # one under way
    try:
        for format in ("mcap", "json", "csv"):
            refused(
                server.client.get(f"/api/runs/{run_id}?format={format}", headers=AUTH),
                409,
                "export_busy",
                "one such export at a time",
                "try again",
            )
    finally:
        slot.release()
    r = server.client.get(f"/api/runs/{run_id}?format=mcap", headers=AUTH)
    assert r.status_code == 200 and r.content == b"exported"
    # neither a refused nor a finished export keeps the slot
    refused(server.client.get("/api/runs/99?format=mcap", headers=AUTH), 404, "not_found")
    assert slot.acquire(blocking=False)
    slot.release()


def test_an_export_that_fails_says_why(server: Server, monkeypatch: pytest.MonkeyPatch) -> None:
    store = server.runtime.store
    run_id = store.start_run("ugv1", (1.0, 1.0), None)
    store.add_sample(SampleRecord(run_id, 1.0, 1, 1.0, 0.5, 0.5, 0.0, 0.1, 0.0, 1.0, "x", None))
    fake_export(
        monkeypatch,
        "import sys; sys.stderr.write('ispace runs: error: database disk image is malformed\\n');"
        " sys.exit(2)",
    )
    r = server.client.get(f"/api/runs/{run_id}?format=mcap", headers=AUTH)
    refused(r, 503, "store_unavailable", f"export of run {run_id} failed", "malformed")
    assert server.runtime.export_slot.acquire(blocking=False)
    server.runtime.export_slot.release()


def test_the_server_answers_while_a_run_is_exported(
    server: Server, monkeypatch: pytest.MonkeyPatch, tmp_path: Path
) -> None:
    """A long run is exported by a child process, a short one on worker threads: the
    event loop answers /healthz meanwhile, and the store takes a run's start and end."""
    import server.viz.recording as recording

    store = server.runtime.store
    run_id = store.start_run("ugv1", (1.0, 1.0), None)
    store.add_sample(SampleRecord(run_id, 1.0, 1, 1.0, 0.5, 0.5, 0.0, 0.1, 0.0, 1.0, "x", None))
    waiting, release = threading.Event(), threading.Event()

    def slow_chunks(reader: Any, run: int) -> Iterator[bytes]:
        yield b"first"
        waiting.set()
        release.wait(30)
        yield b"last"

    monkeypatch.setattr(recording, "mcap_chunks", slow_chunks)
    flag, started = tmp_path / "go", tmp_path / "started"
    child = (
        "import pathlib, sys, time; out = sys.stdout.buffer; out.write(b'first'); out.flush();"
        f" pathlib.Path({str(started)!r}).touch()\n"
        f"while not pathlib.Path({str(flag)!r}).exists(): time.sleep(0.01)\n"
        "out.write(b'last')"
    )
    for where in ("threads", "child"):
        if where == "child":
            fake_export(monkeypatch, child)
        with ThreadPoolExecutor(2) as pool:
            url = f"/api/runs/{run_id}?format=mcap"
            export = pool.submit(server.client.get, url, headers=AUTH)
            try:
                if where == "threads":
                    assert waiting.wait(30)
                else:
                    deadline = time.monotonic() + 30
                    while not started.exists() and time.monotonic() < deadline:
                        time.sleep(0.01)
                health = pool.submit(server.client.get, "/healthz")
                assert health.result(timeout=30).status_code == 200
                other = store.start_run("ugv2", (1.0, 1.0), None)
                store.end_run(other, "arrived", {})
                assert not export.done()
            finally:
                if where == "threads":
                    release.set()
                else:
                    flag.touch()
            assert export.result(timeout=30).content == b"firstlast"


@pytest.mark.slow
def test_a_long_run_is_exported_by_a_child_process(
    server: Server, monkeypatch: pytest.MonkeyPatch
) -> None:
    """The child's JSON, CSV and MCAP are the worker threads' (the same code, in
    ``ispace runs export``)."""
    import server.api.runs as runs_api

    store = server.runtime.store
    run_id = store.start_run("ugv1", (1.0, 1.0), None)
    for k in range(300):
        store.add_sample(
            SampleRecord(run_id, 1.0 + k, k, 1.0 + k, 0.5, 0.5, 0.0, 0.1, 0.0, 1.0, "x", 0.01)
        )
    store.end_run(run_id, "arrived", {"final": None})
    made = {}
    for where, limit in (("threads", 10**9), ("child", 0)):
        monkeypatch.setattr(
            runs_api, "IN_PROCESS_STEPS", dict.fromkeys(("json", "csv", "mcap"), limit)
        )
        for format in ("json", "csv", "mcap"):
            r = server.client.get(f"/api/runs/{run_id}?format={format}", headers=AUTH)
            assert r.status_code == 200, r.text
            made[where, format] = r.content
    for format in ("json", "csv"):
        assert made["child", format] == made["threads", format]
    assert read_mcap(made["child", "mcap"]) == read_mcap(made["threads", "mcap"])


def test_a_stream_never_started_gives_back_its_child_and_slot() -> None:
    """A client that leaves before its stream begins: the stream is collected unread."""
    import gc

    import server.api.runs as runs_api

    slot = threading.BoundedSemaphore(1)
    assert slot.acquire(blocking=False)
    export = runs_api._Export(slot)
    export.process = subprocess.Popen(
        [sys.executable, "-c", "import time; time.sleep(60)"], stdout=subprocess.PIPE
    )
    stream = runs_api._streamed((b for b in [b"x"]), export)
    del stream
    gc.collect()
    assert export.process.poll() is not None  # killed
    assert slot.acquire(blocking=False)


def test_goals_are_rate_limited_per_ugv(make_server: Callable[..., Server]) -> None:
    """5000 goals in 5 s stored 5000 runs (44 MB)."""
    server = make_server(goal_burst=2, goal_rate_hz=0.01)
    server.seen()
    assert server.goal(*server.scene.goal_xy).status_code == 202
    assert server.goal(*server.scene.goal_xy).status_code == 202
    r = server.goal(*server.scene.goal_xy)
    refused(
        r, 429, "rate_limited", "'ugv1'", "ISPACE_SERVER_GOAL_RATE_HZ", "send the goal again in"
    )
    assert int(r.headers["retry-after"]) >= 90  # 1 goal per 100 s
    assert len(server.runtime.store.runs()) == 2
    # Another UGV has its own bucket; an id that never connected has none.
    server.call(server.runtime.ugv_connected, "ugv2", Outbox(), 3)  # marked, not seen
    refused(server.goal(1.0, 1.0, "ugv2"), 409, "not_ready")
    refused(server.goal(1.0, 1.0, "ugv3"), 404, "unknown_ugv")


def test_runs_when_the_store_fails(server: Server, monkeypatch: pytest.MonkeyPatch) -> None:
    def fail(*args: Any, **kwargs: Any) -> None:
        raise StoreUnavailable("cannot read a run in the run store x: database is locked")

    monkeypatch.setattr(server.runtime.store, "runs", fail)
    monkeypatch.setattr(server.runtime.store, "reader", fail)
    refused(server.client.get("/api/runs", headers=AUTH), 503, "store_unavailable", "locked")
    refused(server.client.get("/api/runs/1", headers=AUTH), 503, "store_unavailable", "locked")


# -- the WebSocket endpoints ----------------------------------------------------------


def closed(server: Server, path: str, headers: dict[str, str]) -> WebSocketDisconnect:
    with (
        pytest.raises(WebSocketDisconnect) as info,
        server.client.websocket_connect(path, headers=headers) as ws,
    ):
        ws.receive_text()
    return info.value


@pytest.mark.parametrize("path", ["/ws/camera", "/ws/ugv/ugv1", "/ws/telemetry"])
def test_the_websockets_need_the_token(server: Server, path: str) -> None:
    for headers in ({}, {"Authorization": "Bearer wrong"}):
        close = closed(server, path, headers)
        # 4401, not 1008: the UGV and the camera stop on it, and retry a 1008.
        assert close.code == 4401 and "token" in close.reason


@pytest.mark.parametrize("bad", BAD_IDS)
def test_the_ugv_websocket_refuses_the_ids_the_routes_refuse(server: Server, bad: str) -> None:
    """ugvé was let in by str.isalnum, and then could never be addressed over HTTP."""
    close = closed(server, f"/ws/ugv/{bad}", AUTH)
    assert close.code == 1008
    assert close.reason.startswith("a UGV id is 1 to 32 ASCII letters, digits, '-' or '_'")
    assert server.runtime.ugvs == {}


def test_a_ugv_that_drives_can_be_addressed(server: Server) -> None:
    for ugv_id in ("ugv_2", "A-b_9", "x" * 32):
        with server.client.websocket_connect(f"/ws/ugv/{ugv_id}", headers=AUTH):
            r = server.client.get(f"/api/ugvs/{ugv_id}", headers=AUTH)
            assert r.status_code == 200 and r.json()["id"] == ugv_id
            assert r.json()["connected"] is True


def test_a_second_connection_for_a_ugv_is_refused(server: Server) -> None:
    server.connect("ugv1")
    close = closed(server, "/ws/ugv/ugv1", AUTH)
    assert close.code == 1008 and "already connected" in close.reason


def test_the_camera_websocket_makes_the_map_from_its_first_frame(server: Server) -> None:
    """No upload: a UGV's map comes from the camera's first frame (once its clock is
    synchronized, which the server asks for at once)."""
    server.connect()
    with server.client.websocket_connect("/ws/camera", headers=AUTH) as ws:
        request = json.loads(ws.receive_text())
        assert request["type"] == "sync"
        now = time.time()
        ws.send_text(json.dumps({"type": "sync", "t1": request["t1"], "t2": now, "t3": now}))
        ws.send_bytes(encode_frame(1, time.time(), server.camera.jpeg(server.scene.start)))
        deadline = time.monotonic() + 10
        while not (info := server.client.get("/api/workspace", headers=AUTH).json())["has_map"]:
            assert time.monotonic() < deadline, "no map from the camera's frame"
            time.sleep(0.05)
    assert info["uploaded"] is False
    status = server.client.get("/api/ugvs/ugv1", headers=AUTH).json()
    assert status["pose"] is not None  # and the UGV is seen in it


def test_the_telemetry_websocket_streams_the_status(server: Server) -> None:
    server.seen()
    with server.client.websocket_connect(f"/ws/telemetry?token={TOKEN}") as ws:
        server.show()
        status = json.loads(ws.receive_text())
    assert status["type"] == "status" and status["ugvs"][0]["id"] == "ugv1"


def test_the_ugvs_are_listed_by_priority_with_their_markers(server: Server) -> None:
    with (
        server.client.websocket_connect("/ws/ugv/ugv10?marker=2", headers=AUTH),
        server.client.websocket_connect("/ws/ugv/ugv2?marker=1", headers=AUTH),
    ):
        r = server.client.get("/api/ugvs", headers=AUTH)
        assert r.status_code == 200
        listed = r.json()["ugvs"]
        # Natural order of ids: ugv2 before ugv10 (ugv2 has the priority).
        assert [(u["id"], u["marker"], u["connected"]) for u in listed] == [
            ("ugv2", 1, True),
            ("ugv10", 2, True),
        ]
        # A marker another connected UGV carries could not be told apart: refused.
        close = closed(server, "/ws/ugv/ugv3?marker=1", AUTH)
        assert close.code == 1008 and "marker 1" in close.reason and "ugv2" in close.reason
    assert server.client.get("/api/ugvs", headers=AUTH).json() == {"ugvs": []}
    assert server.client.get("/api/ugvs").status_code == 401


@pytest.mark.parametrize("bad", ["16", "49", "-1", "x", "1.5", "9999"])
def test_a_marker_that_names_no_ugv_is_refused(server: Server, bad: str) -> None:
    close = closed(server, f"/ws/ugv/ugv1?marker={bad}", AUTH)
    assert close.code == 1008 and "marker" in close.reason
    assert server.runtime.ugvs == {}


def test_a_camera_faster_than_the_server_is_served_newest_first(
    server: Server, monkeypatch: pytest.MonkeyPatch
) -> None:
    """A server slower than its camera (a busy machine) once took every frame in turn,
    and fell behind for good: on a loaded 2-core machine it steered by frames 13 s old
    while the UGV drove on. Now the frames that arrive while one is processed replace
    one another, and the next one processed is the newest."""
    runtime = server.client.app.state.runtime  # type: ignore[attr-defined]
    processed: list[int] = []
    original = runtime.process_frame

    async def slow(frame: Any, source: int = 0, use: bool = True) -> None:
        processed.append(frame.seq)
        await asyncio.sleep(0.1)  # a frame takes longer than the camera's period
        await original(frame, source, use)

    monkeypatch.setattr(runtime, "process_frame", slow)
    server.connect()
    sent = 20
    with server.client.websocket_connect("/ws/camera", headers=AUTH) as ws:
        request = json.loads(ws.receive_text())
        now = time.time()
        ws.send_text(json.dumps({"type": "sync", "t1": request["t1"], "t2": now, "t3": now}))
        jpeg = server.camera.jpeg(server.scene.start)
        for seq in range(1, sent + 1):
            ws.send_bytes(encode_frame(seq, time.time(), jpeg))
        deadline = time.monotonic() + 10
        while not processed or processed[-1] != sent:
            assert time.monotonic() < deadline, f"the newest frame was not processed: {processed}"
            time.sleep(0.02)
    assert processed == sorted(processed) and len(processed) < sent, processed
    metrics = server.client.get("/metrics", headers=AUTH).text
    superseded = next(
        float(line.split()[1])
        for line in metrics.splitlines()
        if line.startswith("ispace_superseded_frames_total ")
    )
    assert superseded == sent - len(processed)
