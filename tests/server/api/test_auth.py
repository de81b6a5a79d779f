"""Who may call what: everything under /api needs the bearer token, /healthz never does,
and /metrics does only when the metrics_token setting says so; the OpenAPI document says
the same, and documents the error body the server really sends."""

from __future__ import annotations

import re
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest
from fastapi.testclient import TestClient

from server.app import create_app
from server.settings import ServerSettings

TOKEN = "auth-test-token"
AUTH = {"Authorization": f"Bearer {TOKEN}"}


def client_for(tmp_path: Path, **settings: Any) -> TestClient:
    app = create_app(
        ServerSettings(ISPACE_TOKEN=TOKEN, db_path=tmp_path / "runs.sqlite3", **settings)
    )
    return TestClient(app)


@pytest.fixture
def client(tmp_path: Path) -> Iterator[TestClient]:
    with client_for(tmp_path) as c:  # `with`: the lifespan makes app.state.runtime
        yield c


def assert_refused(r: Any) -> None:
    assert r.status_code == 401, r.text
    assert r.json()["error"] == "unauthorized" and "Bearer" in r.json()["detail"]
    assert r.headers["www-authenticate"] == "Bearer"


@pytest.mark.parametrize("path", ["/api/runs", "/api/runs/1", "/api/ugvs/x", "/api/workspace"])
def test_api_reads_need_the_token(client: TestClient, path: str) -> None:
    assert_refused(client.get(path))
    assert_refused(client.get(path, headers={"Authorization": "Bearer wrong"}))
    assert_refused(client.get(path, headers={"Authorization": f"Basic {TOKEN}"}))
    assert client.get(path, headers=AUTH).status_code in (200, 404)


def test_every_documented_api_operation_refuses_a_missing_token(client: TestClient) -> None:
    """Also before it looks at the parameters: "nope" is no overlay layer, yet the
    answer is 401, not 422 (an unauthenticated caller learns nothing of the API)."""
    paths = client.get("/openapi.json").json()["paths"]
    api = {p: ops for p, ops in paths.items() if p.startswith("/api/")}
    assert len(api) >= 8
    for template, operations in api.items():
        path = re.sub(r"\{[^}]+\}", "nope", template)
        for method in operations:
            assert_refused(client.request(method.upper(), path))


def test_health_is_open_and_metrics_open_by_default(client: TestClient) -> None:
    assert client.get("/healthz").json() == {"status": "ok"}
    r = client.get("/metrics")
    assert r.status_code == 200 and r.headers["content-type"].startswith("text/plain")
    assert "ispace_frames_total" in r.text


def test_metrics_can_require_the_token(tmp_path: Path) -> None:
    with client_for(tmp_path, metrics_token=True) as c:
        assert_refused(c.get("/metrics"))
        assert c.get("/metrics", headers=AUTH).status_code == 200
        assert c.get("/healthz").status_code == 200
        op = c.get("/openapi.json").json()["paths"]["/metrics"]["get"]
        assert op["security"] == [{"bearerToken": []}] and "401" in op["responses"]


def test_the_metrics_setting_comes_from_the_environment(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setenv("ISPACE_SERVER_METRICS_TOKEN", "true")
    assert ServerSettings().metrics_token is True


def test_the_document_has_the_security_scheme_and_the_real_error_body(
    client: TestClient,
) -> None:
    doc = client.get("/openapi.json").json()
    scheme = doc["components"]["securitySchemes"]["bearerToken"]
    assert scheme["type"] == "http" and scheme["scheme"] == "bearer"
    for path, operations in doc["paths"].items():
        for method, op in operations.items():
            protected = path.startswith("/api/")
            assert ("security" in op) is protected, (method, path)
            if protected:
                assert op["security"] == [{"bearerToken": []}]
                assert "401" in op["responses"], (method, path)
    schemas = doc["components"]["schemas"]
    assert "HTTPValidationError" not in schemas and "ValidationError" not in schemas
    assert set(schemas["ErrorBody"]["required"]) == {"error", "detail"}
    invalid = doc["paths"]["/api/runs/{run_id}"]["get"]["responses"]["422"]
    assert invalid["content"]["application/json"]["schema"] == {
        "$ref": "#/components/schemas/ErrorBody"
    }
    # and it is what a 422 really looks like
    body = client.get("/api/runs/0", headers=AUTH).json()
    assert set(body) == {"error", "detail"} and body["error"] == "invalid_request"


def test_a_405_names_every_method_of_the_path(client: TestClient) -> None:
    r = client.delete("/api/workspace", headers=AUTH)
    assert r.status_code == 405 and r.headers["allow"] == "GET, PUT"
    assert r.json()["error"] == "method_not_allowed"
