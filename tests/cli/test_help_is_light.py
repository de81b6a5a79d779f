"""``ispace COMMAND --help`` prints at once (issue 24: ``simulate --help`` took 2 s, since
it imported the harness first): no command's help loads the simulation, the server's
runtime, numba, SciPy, OpenCV or matplotlib. Checked in a fresh interpreter, by what
``sys.modules`` holds after the help is printed."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

import ispace_cli

REPO = Path(__file__).resolve().parents[2]
HEAVY_PACKAGES = ("numba", "cv2", "scipy", "matplotlib", "skfmm", "dask", "fastapi", "uvicorn")
HEAVY_MODULES = (
    "experiments.harness",
    "experiments.runner",
    "experiments.catalog",
    "server.runtime",
    "server.navigator",
    "camera_sim.camera",
)

PROBE = """
import json, sys
import ispace_cli
try:
    ispace_cli.main([sys.argv[1], "--help"])
except SystemExit as done:
    assert done.code in (0, None), done.code
print(json.dumps(sorted(sys.modules)), file=sys.stderr)
"""


@pytest.mark.parametrize("command", list(ispace_cli.COMMANDS))
def test_help_loads_nothing_heavy(command):
    proc = subprocess.run(
        [sys.executable, "-c", PROBE, command],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    assert "usage: ispace" in proc.stdout
    loaded = json.loads(proc.stderr.strip().splitlines()[-1])
    heavy = sorted(
        m for m in loaded if m.split(".")[0] in HEAVY_PACKAGES or m.startswith(HEAVY_MODULES)
    )
    assert not heavy, f"ispace {command} --help loaded {heavy[:8]}"


def test_the_light_list_of_experiments_is_the_catalogs():
    from experiments.catalog import EXPERIMENTS
    from experiments.choices import EXPERIMENT_NAMES

    assert tuple(EXPERIMENTS) == EXPERIMENT_NAMES
