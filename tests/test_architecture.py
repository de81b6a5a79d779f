"""The package layout of DESIGN.md section 2, derived from the tree, not from a list of
files: every module of every package is parsed (``ast``, imports inside functions and
``TYPE_CHECKING`` blocks included), so a new module is checked without editing this test.

- Imports between packages go one way: ``shared`` <- ``server``, ``ugv_client``,
  ``camera_sim`` (none imports another) <- ``experiments`` <- ``bench``; ``netem`` is a
  tool that imports only ``shared``; ``ispace_cli``, the dispatcher, imports only
  ``shared`` and names the rest as strings.
- Every module is a pure core (no asyncio, fastapi, starlette, uvicorn, websockets or
  socket; no ``open(`` or ``print(``) unless it is a command module (one the dispatcher
  names, or a ``command.py`` or ``*_command.py``) or declared a shell below. A new
  module is a core by default.
- ``ispace ugv``, ``camera`` and ``netem`` load neither the server, the experiments,
  matplotlib, numba, SciPy nor OpenCV.
- No module imports another that imports it back, directly or round a longer circle.
- No package imports the tests; nothing writes another object's private attributes,
  nor a Navigator's from outside it; the API shell raises only typed errors and
  returns models.
"""

from __future__ import annotations

import ast
import importlib
import subprocess
import sys
from collections.abc import Iterator
from pathlib import Path

import pytest

import ispace_cli

REPO = Path(__file__).resolve().parents[1]
NOT_PACKAGES = {"tests"}

# Which packages each package may import (besides itself and third-party ones).
PROCESS = {"shared"}
MAY_IMPORT: dict[str, set[str]] = {
    "shared": set(),
    "server": PROCESS,
    "ugv_client": PROCESS,
    "camera_sim": PROCESS,
    "netem": PROCESS,
    "experiments": {"shared", "server", "ugv_client", "camera_sim"},
    "bench": {"shared", "server", "ugv_client", "camera_sim", "experiments"},
    "ispace_cli": {"shared"},
}

FORBIDDEN_IN_CORES = {"asyncio", "fastapi", "starlette", "uvicorn", "websockets", "socket"}
# The I/O shells, per package, as paths inside the package: a module, or a folder (all
# of it). Everything else is a core, which a new module is too unless it is added here.
SHELLS: dict[str, set[str]] = {
    "shared": {
        "files.py",  # reads the files a user names, with a bound
        "tasks.py",  # asyncio: how the process commands run their tasks and end
    },
    "server": {
        "api",  # the FastAPI routes and WebSocket endpoints
        "app.py",
        "runtime.py",  # sockets, tasks and the store around the sans-I/O session
        "peers.py",
        "ws_protocol.py",
        "store.py",  # SQLite
        "maps.py",  # reads map files
        "viz/channels.py",  # Foxglove SDK channels: logging hands bytes to its sinks
        "viz/live.py",  # the Foxglove WebSocket server
        "viz/gate.py",  # the Foxglove port's gate: checks the token and Origin, relays
        "viz/recording.py",  # reads the run store, writes MCAP
    },
    "ugv_client": {"process.py"},
    "camera_sim": {
        "process.py",
        "source.py",  # VideoCapture on a reader thread
        "video.py",  # writes video files
    },
    "netem": {"proxy.py", "control.py"},
    "experiments": {
        "runner.py",  # worker pool and CSV
        "plots.py",
        "networked.py",
        "launcher.py",  # child processes, HTTP
        "rig.py",  # real processes on loopback for the tests and the benchmarks
        "executors.py",  # process pools and Dask clusters
    },
    "bench": {"."},  # benchmark scripts: they time and print
    "ispace_cli": {"."},  # the dispatcher prints the one-line errors
}

# Subcommands that must start light: (command, modules that must not be loaded).
LIGHT_COMMANDS = ("ugv", "camera", "netem")
HEAVY = ("server", "experiments", "matplotlib", "numba", "scipy", "cv2")


def packages() -> list[str]:
    return sorted(
        p.name
        for p in REPO.iterdir()
        if (p / "__init__.py").is_file() and p.name not in NOT_PACKAGES
    )


def modules(package: str) -> Iterator[Path]:
    yield from sorted((REPO / package).rglob("*.py"))


def all_modules() -> list[Path]:
    return [path for package in packages() for path in modules(package)]


def imports(path: Path) -> Iterator[tuple[str, int]]:
    """Every absolute import in the module (top-level name, line), wherever it is."""
    tree = ast.parse(path.read_text(), filename=str(path))
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                yield alias.name.split(".")[0], node.lineno
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            yield node.module.split(".")[0], node.lineno


def rel(path: Path) -> str:
    return str(path.relative_to(REPO))


# The modules the dispatcher names are the command lines: shells.
COMMAND_MODULES = {command.module for command in ispace_cli.COMMANDS.values()}


def is_shell(path: Path) -> bool:
    package, *inside = path.relative_to(REPO).parts
    module = ".".join(path.relative_to(REPO).with_suffix("").parts)
    if module in COMMAND_MODULES or path.name == "command.py" or path.name.endswith("_command.py"):
        return True
    shells = SHELLS.get(package, set())
    return "." in shells or any("/".join(inside[:n]) in shells for n in range(1, len(inside) + 1))


def test_every_package_has_a_place_in_the_direction():
    assert set(packages()) == set(MAY_IMPORT), (
        "a package was added or removed: give it its place in MAY_IMPORT and SHELLS"
    )
    assert set(SHELLS) == set(MAY_IMPORT)


def test_the_declared_shells_exist():
    missing = [
        f"{package}/{entry}"
        for package, entries in SHELLS.items()
        for entry in entries
        if not (REPO / package / entry).exists()
    ]
    assert not missing, f"declared shells that are not in the tree: {missing}"


@pytest.mark.parametrize("package", sorted(MAY_IMPORT))
def test_imports_between_packages_go_one_way(package):
    own = set(packages())
    allowed = MAY_IMPORT[package] | {package}
    wrong = [
        f"{rel(path)}:{line}: {package} imports {name}"
        for path in modules(package)
        for name, line in imports(path)
        if name in own and name not in allowed
    ]
    assert not wrong, "\n".join(wrong)


def test_relative_imports_are_not_used():
    # They would hide an import from the direction check above.
    found = [
        f"{rel(path)}:{node.lineno}"
        for path in all_modules()
        for node in ast.walk(ast.parse(path.read_text()))
        if isinstance(node, ast.ImportFrom) and node.level > 0
    ]
    assert not found, found


CORES = [path for path in all_modules() if not is_shell(path)]


@pytest.mark.parametrize("path", CORES, ids=rel)
def test_core_module_does_no_io(path):
    io = sorted(
        f"{rel(path)}:{line}: imports {name}"
        for name, line in imports(path)
        if name in FORBIDDEN_IN_CORES
    )
    assert not io, "a core does no I/O; if this module is a shell, declare it in SHELLS:\n" + (
        "\n".join(io)
    )
    source = path.read_text()
    for call in ("open(", "print("):
        lines = [n for n, text in enumerate(source.splitlines(), 1) if call in text]
        assert not lines, f"{rel(path)}:{lines[0]}: {call} in a core module"


def test_the_cores_are_most_of_the_code():
    # The rule is "core unless declared": the known cores must be found as such.
    for core in (
        "shared/wire.py",
        "shared/images.py",
        "server/navigator.py",
        "server/session.py",
        "server/planning/hpf.py",
        "server/control/gsm.py",
        "server/vision/localize.py",
        "ugv_client/intake.py",
        "ugv_client/kinematics.py",
        "camera_sim/camera.py",
        "experiments/harness.py",
        "netem/schedule.py",
    ):
        assert REPO / core in CORES, core


def test_every_command_is_registered_by_the_module_the_dispatcher_names():
    import argparse

    for name, command in ispace_cli.COMMANDS.items():
        assert (REPO / (command.module.replace(".", "/") + ".py")).is_file(), command.module
        parser = argparse.ArgumentParser()
        sub = parser.add_subparsers(dest="command")
        importlib.import_module(command.module).register(sub)
        assert list(sub.choices) == [name], (command.module, list(sub.choices))
        # The help line the dispatcher lists is the module's own.
        (action,) = sub._choices_actions
        assert action.help == command.help, name


@pytest.mark.parametrize("command", LIGHT_COMMANDS)
def test_light_commands_load_nothing_heavy(command):
    """Not the server, the experiments, matplotlib, numba, SciPy or OpenCV: a UGV, a
    camera or a netem proxy on a small machine answers --help at once."""
    proc = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "ispace_cli", command, "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 0, proc.stderr[-2000:]
    loaded = {
        line.rsplit("|", 1)[1].strip()
        for line in proc.stderr.splitlines()
        if line.startswith("import time:") and "|" in line
    }
    assert loaded, "no -X importtime output"
    heavy = sorted(m for m in loaded if m.split(".")[0] in HEAVY)
    assert not heavy, f"ispace {command} --help loaded {heavy}"


def module_name(path: Path) -> str:
    name = ".".join(path.relative_to(REPO).with_suffix("").parts)
    return name.removesuffix(".__init__")


def import_graph() -> dict[str, set[str]]:
    """Module to the modules of the tree it imports (``from a import b`` counts as an
    import of ``a.b`` when that is a module), wherever the import stands."""
    names = {module_name(path): path for path in all_modules()}
    graph: dict[str, set[str]] = {name: set() for name in names}
    for name, path in names.items():
        for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
            if isinstance(node, ast.Import):
                targets = [alias.name for alias in node.names]
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                targets = [node.module] + [f"{node.module}.{a.name}" for a in node.names]
            else:
                continue
            for target in targets:
                while target and target not in names:
                    target = target.rpartition(".")[0]
                if target and target != name:
                    graph[name].add(target)
    return graph


def circles(graph: dict[str, set[str]]) -> list[list[str]]:
    """The strongly connected components of more than one module (Tarjan's)."""
    index: dict[str, int] = {}
    low: dict[str, int] = {}
    stack: list[str] = []
    on_stack: set[str] = set()
    found: list[list[str]] = []

    def visit(v: str) -> None:
        index[v] = low[v] = len(index)
        stack.append(v)
        on_stack.add(v)
        for w in sorted(graph[v]):
            if w not in index:
                visit(w)
                low[v] = min(low[v], low[w])
            elif w in on_stack:
                low[v] = min(low[v], index[w])
        if low[v] == index[v]:
            component = []
            while True:
                w = stack.pop()
                on_stack.discard(w)
                component.append(w)
                if w == v:
                    break
            if len(component) > 1:
                found.append(sorted(component))

    for v in sorted(graph):
        if v not in index:
            visit(v)
    return found


def test_no_import_circles():
    """Each circle is a pair of modules that cannot be read, tested or changed apart."""
    assert circles(import_graph()) == []


def test_the_circle_finder_finds_a_circle():
    graph = {"a": {"b"}, "b": {"c"}, "c": {"a"}, "d": {"a"}}
    assert circles(graph) == [["a", "b", "c"]]


def test_no_package_imports_the_tests():
    found = [
        f"{rel(path)}:{line}"
        for path in all_modules()
        for name, line in imports(path)
        if name == "tests"
    ]
    assert not found, found


def attribute_writes(path: Path) -> Iterator[tuple[ast.Attribute, int]]:
    for node in ast.walk(ast.parse(path.read_text(), filename=str(path))):
        if isinstance(node, ast.Assign | ast.AugAssign | ast.AnnAssign):
            targets = node.targets if isinstance(node, ast.Assign) else [node.target]
            for target in targets:
                parts = target.elts if isinstance(target, ast.Tuple) else [target]
                for part in parts:
                    if isinstance(part, ast.Attribute):
                        yield part, node.lineno


def test_nothing_writes_another_objects_private_attributes():
    found = [
        f"{rel(path)}:{line}: {ast.unparse(target)}"
        for path in all_modules()
        for target, line in attribute_writes(path)
        if target.attr.startswith("_")
        and not target.attr.startswith("__")
        and not (isinstance(target.value, ast.Name) and target.value.id in ("self", "cls"))
    ]
    assert not found, "\n".join(found)


def test_only_the_navigator_writes_a_navigators_attributes():
    """Its Session passes it what it needs (the link, the planner, the peers) through
    its constructor and its methods (a new map: a new Navigator)."""

    def names_a_navigator(node: ast.expr) -> bool:
        if isinstance(node, ast.Name):
            return node.id in ("nav", "navigator")
        return isinstance(node, ast.Attribute) and node.attr == "navigator"

    found = [
        f"{rel(path)}:{line}: {ast.unparse(target)}"
        for path in all_modules()
        if rel(path) != "server/navigator.py"
        for target, line in attribute_writes(path)
        if names_a_navigator(target.value)
    ]
    assert not found, "\n".join(found)


def test_the_api_raises_typed_errors_and_returns_models():
    """Every failure is an IspaceError (server.api.errors maps it to its status), and
    every route says what it returns."""
    found = []
    for path in (REPO / "server" / "api").rglob("*.py"):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Raise) and node.exc is not None:
                call = node.exc.func if isinstance(node.exc, ast.Call) else node.exc
                if ast.unparse(call).endswith("HTTPException"):
                    found.append(f"{rel(path)}:{node.lineno}: raises a raw HTTPException")
            route = isinstance(node, ast.FunctionDef | ast.AsyncFunctionDef) and any(
                ast.unparse(d).startswith(("router.", "app.")) for d in node.decorator_list
            )
            if route and "dict[str, Any]" in ast.unparse(node.returns or ast.Constant(None)):
                found.append(f"{rel(path)}:{node.lineno}: {node.name} returns a dict")
    assert not found, "\n".join(found)
