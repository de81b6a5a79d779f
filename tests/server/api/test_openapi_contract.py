"""The OpenAPI document is the contract that generated clients and fuzzers go by:
schemathesis derives requests for every operation from it (its examples, the edges of
each parameter, and random data), sends them in process to the ASGI app with the token,
and runs all its checks on each response: no 5xx; every status, content type, header and
body as documented; invalid input refused and valid input not; a missing or wrong token
refused where the document says security applies; a 405 whose Allow header names the
documented methods."""

from __future__ import annotations

import tempfile
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import pytest

schemathesis = pytest.importorskip("schemathesis")

from schemathesis.config import SchemathesisConfig  # noqa: E402

from camera_sim.camera import Camera  # noqa: E402
from camera_sim.scenes import scene_by_name  # noqa: E402
from server.app import create_app  # noqa: E402
from server.settings import ServerSettings  # noqa: E402

TOKEN = "contract-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}
# Per operation and phase: the 13 operations take about 20 s in all at 20.
MAX_EXAMPLES = 20

# The repo's schemathesis.toml (what `st run` reads there too) lists the refusals of
# schema-valid input that no schema can express, such as a workspace image that is not
# the camera's view; here it gets the token, all checks and the examples' budget.
PROJECT_CONFIG = Path(__file__).resolve().parents[3] / "schemathesis.toml"
CONFIG = SchemathesisConfig.from_dict(
    {
        **tomllib.loads(PROJECT_CONFIG.read_text()),
        "headers": AUTH,
        "checks": {"enabled": True},  # all of them
        "generation": {"max-examples": MAX_EXAMPLES},
    }
)

# The schema is loaded at collection, when no pytest fixture exists yet (schemathesis's
# fixture-based loader does not work with this pytest), so the store's folder is made
# here and removed by the fixture below.
STORE = tempfile.TemporaryDirectory(prefix="ispace-contract-")
APP = create_app(ServerSettings(ISPACE_TOKEN=TOKEN, db_path=Path(STORE.name) / "runs.sqlite3"))
SCHEMA = schemathesis.openapi.from_asgi("/openapi.json", APP, config=CONFIG)


@pytest.fixture(scope="module", autouse=True)
def _store() -> Iterator[None]:
    yield
    STORE.cleanup()


@pytest.fixture(autouse=True)
def _seeded() -> None:
    """A workspace and a stored run, so the image and run routes answer 200 as well as
    404, and those bodies are checked too. Schemathesis runs the app's lifespan from the
    first request of each test to its end, so the workspace is uploaded for each."""
    scene = scene_by_name("several-boxes")
    _, png = cv2.imencode(".png", Camera(scene).frame(None))
    upload = SCHEMA["/api/workspace"]["PUT"].Case(body=png.tobytes(), media_type="image/png")
    response = upload.call(headers=AUTH)
    assert response.status_code == 200, response.text
    store = APP.state.runtime.store
    if not store.runs():
        run_id = store.start_run("ugv1", scene.goal_xy, scene.start)
        store.end_run(run_id, "arrived", {"duration_s": 1.0})


@SCHEMA.parametrize()
def test_the_server_keeps_its_openapi_contract(case: Any) -> None:
    case.call_and_validate()
