"""The built-in scenes' names and files, apart from the scenes themselves: a command's
``--help`` lists them without loading OpenCV (:mod:`camera_sim.scenes` draws with it).
"""

from __future__ import annotations

import argparse
from pathlib import Path

from shared.errors import UnreadableInput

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
ALL_SCENES: tuple[str, ...] = SCENES + FLEET_SCENES
"""Every built-in scene, one UGV's then the fleets': the one list every command's help
and every error names."""


def builtin_path(name: str) -> Path | None:
    """The file of the built-in scene ``name``; None when there is no such scene."""
    if name in FLEET_SCENES:
        return FLEET_DIR / f"{name}.json"
    if name in SCENES:
        return SCENARIO_DIR / f"{name}.json"
    return None


def scenes_help(default: str | None = DEFAULT_SCENE) -> str:
    """What ``--scene`` says: the built-in scenes, the fleets apart."""
    text = f"a built-in scene: {', '.join(SCENES)}; with several UGVs: {', '.join(FLEET_SCENES)}"
    return text + (f" (default {default})" if default else "")


SCENARIO_HELP = (
    "a scenario file (JSON: obstacles, movers, each UGV's start and goal; docs/live-world.md), "
    f"or a built-in scenario's name ({', '.join(ALL_SCENES)}), whose files are in "
    f"{SCENARIO_DIR} and {FLEET_DIR}: copy one to start your own"
)


def scenario_file(text: str | Path) -> Path:
    """The file a ``--scenario`` names: a path, or else a built-in scenario's name (a
    file of that name comes first); UnreadableInput, naming the built-in ones and where
    they are, when it is neither."""
    path = Path(text)
    if path.exists():
        return path
    builtin = builtin_path(str(text))
    if builtin is not None:
        return builtin
    raise UnreadableInput(
        f"{text}: no such file, nor a built-in scenario ({', '.join(ALL_SCENES)}; their "
        f"files are in {SCENARIO_DIR})"
    )


def scenario_argument(text: str) -> Path:
    """:func:`scenario_file` as an argparse type: a bad one is argparse's one line."""
    try:
        return scenario_file(text)
    except UnreadableInput as err:
        raise argparse.ArgumentTypeError(str(err)) from None
