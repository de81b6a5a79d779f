"""The built-in scenes' names and files, apart from the scenes themselves: a command's
``--help`` lists them without loading OpenCV (:mod:`camera_sim.scenes` draws with it).
"""

from __future__ import annotations

from pathlib import Path

SCENARIO_DIR = Path(__file__).parent / "scenarios"
"""The built-in scenes, as scenario files (package data): one per ``<name>.json``."""

SCENES: tuple[str, ...] = tuple(sorted(p.stem for p in SCENARIO_DIR.glob("*.json")))
# The paper's workspaces (Fig. 10 and section III): still worlds, no movers. The
# experiments about the paper iterate these; the moving ones have their own.
STILL_SCENES: tuple[str, ...] = (
    "several-boxes",
    "mixed-shapes",
    "few-large",
    "cluttered-room",
    "corridor",
    "barrier",
)
DEFAULT_SCENE = "several-boxes"
FLEET_DIR = SCENARIO_DIR / "fleet"
"""Built-in scenarios with several UGVs (seen at 640 x 480, for their markers)."""
FLEET_SCENES: tuple[str, ...] = tuple(sorted(p.stem for p in FLEET_DIR.glob("*.json")))
