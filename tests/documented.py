"""Documented commands that a test runs itself, in process, to check what they print.

``tests/test_docs.py`` re-runs every command the docs mark, to keep them from rotting.
Where another test already runs that very command (and checks far more than its exit
status), running it twice would only double its cost: such a command is listed here,
with the test file that runs it, and ``test_docs.py`` leaves it to that file. The
covering test takes its arguments from :func:`documented`, which fails if the docs no
longer mark the command: the docs and the test cannot drift apart.
"""

from __future__ import annotations

import shlex

# The documented command, as the docs write it, and the test file that runs it.
COVERED: dict[str, str] = {
    "ispace demo --ugvs 2": "tests/integration/test_fleet.py",
    "ispace simulate --scene fleet-corridor --json": "tests/experiments/test_fleet.py",
}


def documented(text: str) -> list[str]:
    """The arguments after ``ispace`` of a documented command a test covers."""
    from tests.test_docs import all_commands

    assert text in COVERED, f"{text!r} is not in tests/documented.py's COVERED"
    marked = {shlex.join(cmd.argv) for cmd in all_commands()}
    assert text in marked, f"the docs no longer mark {text!r} to be re-run"
    argv = shlex.split(text)
    assert argv[0] == "ispace", text
    return argv[1:]
