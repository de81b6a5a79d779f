"""Schemathesis's own command line, ``st run --checks all``, against the real server,
UGV and camera, as a user runs it from the repo (where it reads schemathesis.toml):
no failure. The in-process contract test (test_openapi_contract.py) cannot reach the
goal's checks, which need a UGV the camera sees.

And the cases it once failed on, one by one: the corners (0, 0) and (4, 3) of the
4 x 3 m map were refused as off the map although the document allowed them (it allowed
+-1e4 m); now the document keeps a goal 0.13 m from the edge, and the corners are
refused as what they are, too near the edge, a wall. A 1 x 1 PNG got a 400 that nothing
explained; now the upload's document says which images it takes."""

from __future__ import annotations

import subprocess
import sys
import tomllib
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import pytest

from experiments.rig import REPO, System

pytest.importorskip("schemathesis")
pytestmark = [pytest.mark.slow, pytest.mark.integration]

GOAL = "/api/ugvs/{ugv_id}/goal"


@pytest.fixture(scope="module")
def system(tmp_path_factory: pytest.TempPathFactory) -> Iterator[System]:
    s = System(tmp_path_factory.mktemp("schemathesis"))
    try:
        s.start_all()
        assert s.upload().status_code == 200
        yield s
    finally:
        s.close()


def expected(operation: str) -> list[str]:
    """The statuses schemathesis.toml lets ``operation`` answer schema-valid input with."""
    config = tomllib.loads((REPO / "schemathesis.toml").read_text())
    (entry,) = [op for op in config["operations"] if op["include-name"] == operation]
    statuses: list[str] = entry["checks"]["positive_data_acceptance"]["expected-statuses"]
    return statuses


def test_the_cases_it_failed_on(system: System) -> None:
    doc: dict[str, Any] = system.http.get("/openapi.json").json()
    goal = doc["components"]["schemas"]["GoalIn"]["properties"]
    assert (goal["x"]["minimum"], goal["x"]["maximum"]) == pytest.approx((0.13, 3.87))
    assert (goal["y"]["minimum"], goal["y"]["maximum"]) == pytest.approx((0.13, 2.87))
    for x, y in [(0.0, 0.0), (4.0, 3.0)]:
        r = system.http.post("/api/ugvs/ugv1/goal", json={"x": x, "y": y}, headers=system.auth)
        assert r.status_code == 422 and r.json()["error"] == "goal_occupied", r.text
        assert "edge of the map" in r.json()["detail"]
    assert "422" in doc["paths"][GOAL]["post"]["responses"]
    assert "422" in expected(f"POST {GOAL}")

    _, png = cv2.imencode(".png", np.zeros((1, 1), np.uint8))
    headers = {**system.auth, "Content-Type": "image/png"}
    r = system.http.put("/api/workspace", content=png.tobytes(), headers=headers)
    # The camera sends 320 x 240 frames: the image is not its view. Without a camera it
    # would be a 422, too coarse to plan on; the upload's document says both.
    assert r.status_code == 400 and r.json()["error"] == "bad_image", r.text
    assert "320x240" in r.json()["detail"]
    put = doc["paths"]["/api/workspace"]["put"]
    assert "camera's frame size" in put["responses"]["400"]["description"]
    assert "at least 80 x 60 px" in put["responses"]["422"]["description"]
    assert {"400", "422"} <= set(expected("PUT /api/workspace"))


def test_st_run_checks_all_finds_nothing(system: System, tmp_path: Path) -> None:
    st = Path(sys.executable).with_name("st")
    proc = subprocess.run(
        [
            str(st),
            # What `st run` finds by itself in the repo; named, so that its cache goes
            # to the test's folder rather than the repo's.
            "--config-file",
            str(REPO / "schemathesis.toml"),
            "run",
            f"http://127.0.0.1:{system.port}/openapi.json",
            "--checks",
            "all",
            "-H",
            f"Authorization: Bearer {system.token}",
            "--workers",
            "1",
            "--max-examples",
            "30",
            "--seed",
            "24",
            "--no-color",
        ],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=600,
    )
    assert proc.returncode == 0, proc.stdout[-6000:] + proc.stderr[-2000:]
    assert "No issues found" in proc.stdout or "passed" in proc.stdout, proc.stdout[-3000:]
