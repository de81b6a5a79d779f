"""A pytest plugin that records what each test cost, for ``tests.tools.timetable``.

``python -m pytest --timing-json times.json`` writes one record per test: its node id,
its file, its tier (``slow`` or fast), its outcome and its seconds (setup, call and
teardown together, so that a module fixture's start-up is charged to the test that
first asked for it, as the wait is).
"""

from __future__ import annotations

import json
import platform
import time
from pathlib import Path
from typing import Any

import pytest

_RECORDS: dict[str, dict[str, Any]] = {}
_STARTED: list[float] = []


def pytest_addoption(parser: pytest.Parser) -> None:
    parser.addoption(
        "--timing-json",
        metavar="PATH",
        default=None,
        help="write each test's seconds, file and tier to PATH (tests/tools/timetable.py)",
    )


def pytest_sessionstart(session: pytest.Session) -> None:
    _STARTED.append(time.monotonic())


def pytest_runtest_logreport(report: pytest.TestReport) -> None:
    record = _RECORDS.setdefault(
        report.nodeid,
        {
            "nodeid": report.nodeid,
            "file": report.nodeid.split("::", 1)[0],
            "slow": "slow" in report.keywords,
            "seconds": 0.0,
            "outcome": "passed",
        },
    )
    record["seconds"] += report.duration
    if report.failed:
        record["outcome"] = "failed"
    elif report.skipped and record["outcome"] == "passed":
        record["outcome"] = "skipped"


def pytest_sessionfinish(session: pytest.Session, exitstatus: int) -> None:
    path = session.config.getoption("--timing-json")
    if not path:
        return
    wall = time.monotonic() - _STARTED[0] if _STARTED else None
    Path(path).write_text(
        json.dumps(
            {
                "wall_s": wall,
                "exit_status": int(exitstatus),
                "machine": f"{platform.machine()}, {platform.python_version()}",
                "args": list(session.config.invocation_params.args),
                "tests": list(_RECORDS.values()),
            },
            indent=1,
        ),
        encoding="utf-8",
    )
