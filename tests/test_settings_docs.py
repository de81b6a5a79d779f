"""The settings tables of docs/operations.md against the settings classes, for every
process: each setting is listed, and each default the table gives is the one the
process has. (The table said ISPACE_UGV_MAX_AGE_S was 3.0 while the code and the
Safety section said 6.5.) The expected values come from the classes, so a setting
added or a default changed later is held to the table too."""

from __future__ import annotations

import enum
import math
import re
from pathlib import Path
from typing import Any

import pytest
from pydantic_settings import BaseSettings

from camera_sim.process import CameraSettings
from server.settings import ServerSettings
from shared.settings_help import default_of, env_names
from ugv_client.settings import UGVSettings

DOC = Path(__file__).resolve().parents[1] / "docs" / "operations.md"
# Each table follows the paragraph that names its prefix.
PROCESSES: dict[str, type[BaseSettings]] = {
    "The server (`ISPACE_SERVER_*`": ServerSettings,
    "The UGV (`ISPACE_UGV_*`": UGVSettings,
    "The camera (`ISPACE_CAMERA_*`": CameraSettings,
}


def table_after(text: str, heading: str) -> list[tuple[str, str]]:
    """(setting cell, default cell) of each row of the first table after ``heading``."""
    lines = text[text.index(heading) :].splitlines()
    start = next((i for i, line in enumerate(lines) if line.startswith("| setting |")), None)
    assert start is not None, f"no settings table after {heading!r}"
    rows = []
    for line in lines[start + 2 :]:
        if not line.startswith("|"):
            break
        cells = [c.strip() for c in line.strip("|").split(" | ")]
        rows.append((cells[0], cells[1]))
    return rows


def documented(text: str, heading: str) -> dict[str, str]:
    """Environment variable (as the table names it) -> the default it gives. A row may
    name several settings, and then gives their defaults in order, comma-separated; an
    option in parentheses (`--port`) is not a setting."""
    found: dict[str, str] = {}
    for names_cell, default_cell in table_after(text, heading):
        names = re.findall(r"`([A-Z][A-Z0-9_]*)`", names_cell.split(" (")[0])
        # "none: off", "empty: ...", "`x` in the working directory": the value comes first
        values = [v.strip() for v in default_cell.split(", ")] if len(names) > 1 else [default_cell]
        assert len(values) == len(names), (names_cell, default_cell)
        for name, value in zip(names, values, strict=True):
            found[name] = value
    return found


def value_of(text: str) -> Any:
    """A default as the table writes it, as a value."""
    head = re.split(r": | in the | \(", text, maxsplit=1)[0].strip().strip("`")
    if head in {"none", "empty"}:
        return None if head == "none" else ""
    if head in {"true", "false"}:
        return head == "true"
    if m := re.fullmatch(r"(\d+) MiB", head):
        return int(m.group(1)) * 2**20
    if m := re.fullmatch(r"(\d+) x (\d+)", head):
        return int(m.group(1)) * int(m.group(2))
    try:
        return float(head)
    except ValueError:
        return head


def same(doc: Any, code: Any) -> bool:
    if isinstance(code, enum.Enum):
        code = code.value
    if isinstance(code, Path):
        code = str(code)
    if isinstance(code, list) and len(code) <= 1:
        code = code[0] if code else ""  # an empty list is written "empty"
    if isinstance(code, bool) or code is None or isinstance(code, str):
        return bool(doc == code)
    numeric = isinstance(doc, int | float) and not isinstance(doc, bool)
    return numeric and math.isclose(doc, float(code))


@pytest.mark.parametrize("heading", list(PROCESSES))
def test_every_setting_is_in_its_table_with_its_default(heading: str) -> None:
    settings = PROCESSES[heading]
    prefix = str(settings.model_config.get("env_prefix"))
    table = documented(DOC.read_text(), heading)
    for field in settings.model_fields:
        names = env_names(settings, field)
        # The table names a setting without the prefix, or in full (ISPACE_TOKEN).
        given = [n for n in names if n in table] + [
            n.removeprefix(prefix) for n in names if n.removeprefix(prefix) in table
        ]
        assert given, f"{names[0]} is not in the table after {heading!r}"
        doc = value_of(table[given[0]])
        code = default_of(settings, field)
        assert same(doc, code), f"{names[0]}: the table says {table[given[0]]!r}, code {code!r}"
    known = {n for f in settings.model_fields for n in env_names(settings, f)}
    stale = [n for n in table if n not in known and prefix + n not in known]
    assert not stale, f"the table after {heading!r} lists settings that are gone: {stale}"


def test_the_table_reader_reads_what_the_tables_write() -> None:
    assert value_of("8 MiB") == 8 * 2**20
    assert value_of("1280 x 1024") == 1280 * 1024
    assert value_of("none: off") is None
    assert value_of("empty: nothing is authorized") == ""
    assert value_of("`ispace-runs.sqlite3` in the working directory") == "ispace-runs.sqlite3"
    assert value_of("0: off") == 0.0 and value_of("true") is True
    assert same(value_of("3.0"), 3.0) and not same(value_of("3.0"), 6.5)
    assert same(value_of("empty: only the server's own"), [])
