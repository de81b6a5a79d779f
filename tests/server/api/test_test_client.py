"""The API tests' client is imported without a warning. Starlette's TestClient (FastAPI's,
and schemathesis's in-process calls) is built on httpx2; with only httpx installed it
warned on every test run that httpx is deprecated there. The test extras install
httpx2, and nothing hides the warning."""

from __future__ import annotations

import subprocess
import sys


def test_the_test_client_imports_without_a_warning() -> None:
    proc = subprocess.run(
        [sys.executable, "-W", "error", "-c", "import fastapi.testclient, starlette.testclient"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
