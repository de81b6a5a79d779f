"""``ispace ugv --help`` lists the environment it reads: every setting, by the name the
process reads it under, with the default the process has (derived here from the
settings class, so a setting added later is checked too)."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

from ugv_client.settings import UGVSettings

REPO = Path(__file__).resolve().parents[2]


def help_text() -> str:
    proc = subprocess.run(
        [sys.executable, "-m", "ispace_cli", "ugv", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert proc.returncode == 0, proc.stderr
    return proc.stdout


def test_ugv_help_lists_every_setting_s_variable_and_default() -> None:
    text = help_text()
    lines = text.splitlines()
    assert "ISPACE_UGV_MAX_AGE_S, default 6.5" in text  # what the Safety section says
    for field, info in UGVSettings.model_fields.items():
        name = "ISPACE_TOKEN" if field == "token" else f"ISPACE_UGV_{field.upper()}"
        (line,) = [line for line in lines if line.strip().startswith(f"{name}")]
        default = info.default
        spelled = {None: "none", "": "empty"}.get(default, str(default))
        assert line.endswith(f", default {spelled}"), line
        if info.description:
            assert info.description.split()[0] in text


def test_the_epilog_keeps_its_lines() -> None:
    # argparse would join the list into one paragraph.
    text = help_text()
    assert "\n  ISPACE_UGV_SERVER, default ws://127.0.0.1:8000\n" in text
