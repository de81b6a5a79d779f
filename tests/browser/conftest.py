"""A real browser (Debian's Chromium, driven by Playwright) against the real processes.

Without /usr/bin/chromium these tests are skipped with the reason, except where
ISPACE_REQUIRE_BROWSER=1 (CI sets it: there a missing browser is a failure).
"""

from __future__ import annotations

import os
from collections.abc import Iterator
from pathlib import Path

import pytest

from experiments.rig import REPO, System

CHROMIUM = Path(os.environ.get("ISPACE_CHROMIUM", "/usr/bin/chromium"))
ARTIFACTS = Path(os.environ.get("ISPACE_ARTIFACTS", REPO / "test-artifacts")) / "browser"
# Without the background-networking flags Chromium keeps dialling Google's hosts, which
# this machine's closed network refuses.
CHROMIUM_ARGS = [
    "--no-sandbox",
    "--disable-gpu",
    "--disable-quic",
    "--no-first-run",
    "--disable-background-networking",
    "--disable-component-update",
    "--disable-sync",
]


@pytest.fixture(scope="module")
def browser() -> Iterator[object]:
    if not CHROMIUM.exists():
        if os.environ.get("ISPACE_REQUIRE_BROWSER") == "1":
            pytest.fail(f"{CHROMIUM} is missing: apt-get install chromium")
        pytest.skip(f"{CHROMIUM} is missing (apt-get install chromium)")
    playwright_api = pytest.importorskip("playwright.sync_api")
    with playwright_api.sync_playwright() as p:
        b = p.chromium.launch(executable_path=str(CHROMIUM), args=CHROMIUM_ARGS)
        try:
            yield b
        finally:
            b.close()


@pytest.fixture(scope="module")
def live(tmp_path_factory: pytest.TempPathFactory, numba_cache_warm: None) -> Iterator[System]:
    """Server, UGV and camera running for the whole module, with the workspace uploaded."""
    s = System(tmp_path_factory.mktemp("dashboard"))
    try:
        s.start_all()
        assert s.upload().status_code == 200
        yield s
    finally:
        s.close()


@pytest.fixture
def shots(request: pytest.FixtureRequest) -> Path:
    ARTIFACTS.mkdir(parents=True, exist_ok=True)
    return ARTIFACTS
