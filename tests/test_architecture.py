"""The pure cores stay free of I/O (DESIGN.md section 2)."""

import ast
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
CORE = [
    "shared",
    "server/vision",
    "server/planning",
    "server/control",
    "server/navigator.py",
    "server/run_summary.py",
    "camera_sim/scenes.py",
    "camera_sim/camera.py",
    "ugv_client/kinematics.py",
    "ugv_client/intake.py",
    "experiments/harness.py",
    "netem/units.py",
    "netem/schedule.py",
]
FORBIDDEN = {"asyncio", "fastapi", "starlette", "uvicorn", "websockets", "socket"}


def core_files():
    for entry in CORE:
        path = REPO / entry
        yield from ([path] if path.is_file() else sorted(path.rglob("*.py")))


def imported_modules(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(alias.name.split(".")[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    return names


@pytest.mark.parametrize("path", list(core_files()), ids=lambda p: str(p.relative_to(REPO)))
def test_core_module_does_no_io(path):
    assert not (imported_modules(path) & FORBIDDEN)
    source = path.read_text()
    assert "open(" not in source and "print(" not in source
