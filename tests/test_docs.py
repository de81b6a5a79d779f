"""The documented commands still run: README.md and docs/*.md cannot rot.

A fenced block is re-run when the line just before it (blank lines aside) is the HTML
comment ``<!-- doc-test -->``, which a rendered page does not show. The comment may
carry settings: ``<!-- doc-test: timeout=120 exit=2 -->`` (defaults: 60 s, exit 0).
Markers inside another fenced block (an example of the syntax) are not markers.

Each line of a marked block (``\\`` continuations joined, ``#`` comments dropped) is
split at ``&&``; every part that starts with ``ispace`` or ``python``/``python3`` is
run, without a shell, in a scratch directory (so ``--plot demo.png`` writes nothing into
the repo); ``python`` gets the repo on ``PYTHONPATH`` (for ``python -m bench.*``), while
``ispace`` runs from the install, as it does for a user. It must exit
with the documented status within the timeout. Other parts (``pip install``,
``. .venv/bin/activate``) are not run: the test runs in the venv they make. The output
is not compared, since figures vary from run to run and machine to machine: the command
must not break.

Commands that serve until stopped (``ispace server``, ``ugv``, ``camera``, ``netem``) or
need Docker are left unmarked, or marked in their ``--help`` form.

Each distinct command runs once, however many pages show it, and not at all here when
another test runs it in process and checks what it prints (``tests/documented.py``).
Only the quick ones (``--help``, ``ispace plan``, the camera's one-shot commands) are in
the fast tier; the rest are ``slow``.
"""

from __future__ import annotations

import os
import re
import shlex
import shutil
import signal
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
PAGES = [REPO / "README.md", *sorted((REPO / "docs").glob("*.md"))]
MARKER = re.compile(r"^\s*<!--\s*doc-test(?:\s*:\s*(?P<opts>.*?))?\s*-->\s*$")
FENCE = re.compile(r"^\s*(?P<fence>`{3,}|~{3,})")
OPTION = re.compile(r"^(timeout|exit)=(\d+)$")
DEFAULT_TIMEOUT_S = 60
OPERATOR = set("();<>|&")


@dataclass(frozen=True)
class DocCommand:
    page: str  # relative to the repo
    line: int  # of the command, 1-based
    argv: tuple[str, ...]
    timeout_s: int = DEFAULT_TIMEOUT_S
    exit_status: int = 0

    @property
    def id(self) -> str:
        text = shlex.join(self.argv)
        return f"{self.page}:{self.line}: {text if len(text) <= 90 else text[:87] + '...'}"

    @property
    def quick(self) -> bool:
        """Prints help, plans the built-in example, or has the camera write one file."""
        return "--help" in self.argv or self.argv[:2] in (("ispace", "plan"), ("ispace", "camera"))


class BadMarker(ValueError):
    pass


def _options(raw: str | None, where: str) -> dict[str, int]:
    opts: dict[str, int] = {}
    for word in (raw or "").split():
        m = OPTION.match(word)
        if m is None:
            raise BadMarker(f"{where}: unknown doc-test setting {word!r} (timeout=S, exit=N)")
        opts[m.group(1)] = int(m.group(2))
    return opts


def _runnable(argv: list[str]) -> bool:
    if not argv:
        return False
    if argv[0] == "ispace":
        return True
    return argv[0] in ("python", "python3") and argv[1:3] != ["-m", "venv"]


def commands_of_line(line: str, where: str) -> list[list[str]]:
    """The runnable commands of one shell line: its ``&&`` parts that start with
    ``ispace`` or ``python``. They run without a shell, so a pipe, a redirection or an
    unquoted ``$`` in such a line is refused: it would be taken literally."""
    lex = shlex.shlex(line, posix=False, punctuation_chars=True)
    lex.whitespace_split = True
    lex.commenters = ""
    tokens: list[str] = []
    for token in lex:
        if token.startswith("#"):  # a comment starts a word, as in sh
            break
        tokens.append(token)
    parts: list[list[str]] = [[]]
    shell_only: list[str] = []
    for token in tokens:
        if token == "&&":
            parts.append([])
        elif set(token) <= OPERATOR:
            shell_only.append(token)
        else:
            if token[0] not in "'\"" and ("$" in token or "`" in token):
                shell_only.append(token)
            parts[-1].append("".join(shlex.split(token)))
    runnable = [argv for argv in parts if _runnable(argv)]
    if runnable and shell_only:
        raise BadMarker(f"{where}: runs without a shell, so {shell_only} would be taken literally")
    for argv in runnable:
        if argv[1:3] == ["-m", "pytest"]:
            raise BadMarker(f"{where}: the test suite is not re-run from the docs")
    return runnable


def commands_in(page: Path, root: Path = REPO) -> list[DocCommand]:
    """The marked commands of one page, in order; ``page`` is named relative to ``root``."""
    rel = page.relative_to(root).as_posix()
    lines = page.read_text(encoding="utf-8").splitlines()
    found: list[DocCommand] = []
    opts: dict[str, int] | None = None  # set by a marker, for the next fenced block
    marker_at = ""
    i = 0
    while i < len(lines):
        line = lines[i]
        marker, fence = MARKER.match(line), FENCE.match(line)
        i += 1
        if marker is not None:
            marker_at = f"{rel}:{i}"
            opts = _options(marker.group("opts"), marker_at)
            continue
        if fence is None:
            if line.strip() and opts is not None:
                raise BadMarker(f"{marker_at}: a doc-test marker must come just before a fence")
            continue
        # A fenced block: find its end (the same character, at least as many).
        close = re.compile(rf"^\s*{re.escape(fence.group('fence'))}{fence.group('fence')[0]}*\s*$")
        body_start = i
        while i < len(lines) and not close.match(lines[i]):
            i += 1
        if i >= len(lines):
            raise BadMarker(f"{rel}:{body_start}: a fenced block is never closed")
        body, i = lines[body_start:i], i + 1
        if opts is None:
            continue
        logical, start = "", body_start
        for n, text in enumerate(body, body_start):
            text = text.rstrip()
            if not logical:
                start = n
            if text.endswith("\\"):
                logical += text[:-1] + " "
                continue
            logical += text
            for argv in commands_of_line(logical, f"{rel}:{start + 1}"):
                found.append(
                    DocCommand(
                        rel,
                        start + 1,
                        tuple(argv),
                        opts.get("timeout", DEFAULT_TIMEOUT_S),
                        opts.get("exit", 0),
                    )
                )
            logical = ""
        opts = None
    if opts is not None:
        raise BadMarker(f"{marker_at}: a doc-test marker must come just before a fence")
    return found


def all_commands() -> list[DocCommand]:
    return [cmd for page in PAGES for cmd in commands_in(page)]


def distinct_commands() -> list[DocCommand]:
    """Each command once (where it first appears), less those another test runs."""
    from tests.documented import COVERED

    seen: dict[tuple[str, ...], DocCommand] = {}
    for cmd in all_commands():
        if cmd.argv in seen:
            # Another page's settings must agree, or one of them would go untested.
            first = seen[cmd.argv]
            assert (cmd.exit_status, cmd.timeout_s) == (first.exit_status, first.timeout_s), (
                f"{cmd.id} and {first.id} are one command with different doc-test settings"
            )
            continue
        seen[cmd.argv] = cmd
    return [cmd for argv, cmd in seen.items() if shlex.join(argv) not in COVERED]


def executable(argv: tuple[str, ...]) -> list[str]:
    """``ispace`` and ``python`` from the venv the test runs in."""
    out = list(argv)
    if out[0] == "ispace":
        beside = Path(sys.executable).with_name("ispace")
        out[0] = str(beside) if beside.exists() else (shutil.which("ispace") or "ispace")
    else:
        out[0] = sys.executable
    return out


def run_command(argv: list[str], cwd: Path, timeout_s: int) -> tuple[int | None, str]:
    """Run in its own process group, so that on a timeout the whole group (``ispace
    demo``'s server, UGV and camera too) is killed, not only the parent. ``python``
    gets the repo on its path, as it has when run from the repo's root (``python -m
    bench.hpf``); ``ispace`` does not, so that it runs from the install, as for a user."""
    env = {**os.environ, "MPLBACKEND": "Agg"}
    if Path(argv[0]) == Path(sys.executable):
        env["PYTHONPATH"] = os.pathsep.join(filter(None, [str(REPO), env.get("PYTHONPATH")]))
    proc = subprocess.Popen(
        argv,
        cwd=cwd,
        env=env,
        stdin=subprocess.DEVNULL,
        stdout=subprocess.PIPE,
        stderr=subprocess.STDOUT,
        text=True,
        start_new_session=True,
    )
    try:
        out, _ = proc.communicate(timeout=timeout_s)
        return proc.returncode, out
    except subprocess.TimeoutExpired:
        os.killpg(proc.pid, signal.SIGKILL)
        out, _ = proc.communicate()
        return None, out


COMMANDS = distinct_commands()


def test_the_docs_mark_commands_to_re_run():
    assert any(cmd.page == "README.md" and cmd.argv[:2] == ("ispace", "demo") for cmd in COMMANDS)
    assert {cmd.page for cmd in COMMANDS} > {"README.md"}, [cmd.id for cmd in COMMANDS]


def test_commands_left_to_other_tests_are_documented_and_run_there():
    from tests.documented import COVERED

    marked = {shlex.join(cmd.argv) for cmd in all_commands()}
    for text, test_file in COVERED.items():
        assert text in marked, f"{text!r} is no longer marked in the docs: drop it from COVERED"
        source = (REPO / test_file).read_text(encoding="utf-8")
        assert f'documented("{text}")' in source, f"{test_file} does not run {text!r}"


@pytest.mark.parametrize(
    "cmd",
    [pytest.param(c, marks=() if c.quick else pytest.mark.slow) for c in COMMANDS],
    ids=[cmd.id for cmd in COMMANDS],
)
def test_documented_command_runs(cmd: DocCommand, tmp_path: Path):
    status, out = run_command(executable(cmd.argv), tmp_path, cmd.timeout_s)
    tail = "\n".join(out.splitlines()[-30:])
    assert status is not None, f"{cmd.id}\ndid not end within {cmd.timeout_s} s:\n{tail}"
    assert status == cmd.exit_status, f"{cmd.id}\nexited {status}, not {cmd.exit_status}:\n{tail}"


LINK = re.compile(r"\]\((?!https?://|mailto:)([^)\s]+)\)")


def slug(heading: str) -> str:
    """GitHub's anchor for a heading: lower case, punctuation dropped, spaces to -."""
    text = re.sub(r"[^\w\- ]", "", heading.strip().lower())
    return text.replace(" ", "-")


def anchors(page: Path) -> set[str]:
    """The anchors of a page's headings (not of ``#`` lines inside fenced blocks)."""
    found: set[str] = set()
    fence = ""  # the open fence, if any
    for line in page.read_text(encoding="utf-8").splitlines():
        m = FENCE.match(line)
        if fence:
            if m and m.group("fence").startswith(fence) and not line.strip(" `~"):
                fence = ""
        elif m:
            fence = m.group("fence")
        elif line.startswith("#"):
            found.add(slug(line.lstrip("#")))
    return found


@pytest.mark.parametrize("page", PAGES, ids=[p.relative_to(REPO).as_posix() for p in PAGES])
def test_relative_links_point_at_files_and_headings(page: Path):
    broken = []
    for target in LINK.findall(page.read_text(encoding="utf-8")):
        name, _, anchor = target.partition("#")
        path = (page.parent / name).resolve() if name else page
        if not path.exists():
            if not path.is_relative_to(REPO):
                continue  # the team folder beside the repo, which may be absent
            broken.append(target)
        elif anchor and path.suffix == ".md" and anchor not in anchors(path):
            broken.append(target)
    assert not broken, f"{page.name}: broken links {broken}"


def test_every_docs_page_is_in_the_index():
    index = (REPO / "docs" / "README.md").read_text(encoding="utf-8")
    pages = [p.name for p in PAGES if p.parent.name == "docs" and p.name != "README.md"]
    assert pages
    assert not [name for name in pages if f"({name})" not in index]


def test_the_marker_parser(tmp_path: Path):
    page = tmp_path / "page.md"
    page.write_text(
        "<!-- doc-test: timeout=5 exit=2 -->\n"
        "```sh\n"
        "pip install -e . && ispace plan nothing.map   # a comment\n"
        "ispace simulate --delay 0.3 \\\n"
        "    --plot out.png\n"
        "python -c \"import sys; print('$HOME')\"\n"
        "curl http://localhost/ | grep x\n"
        "```\n"
        "````\n"
        "<!-- doc-test -->\n"
        "```\n"
        "ispace demo\n"
        "```\n"
        "````\n",
        encoding="utf-8",
    )
    found = [(c.line, c.argv, c.timeout_s, c.exit_status) for c in commands_in(page, tmp_path)]
    assert found == [
        (3, ("ispace", "plan", "nothing.map"), 5, 2),
        (4, ("ispace", "simulate", "--delay", "0.3", "--plot", "out.png"), 5, 2),
        (6, ("python", "-c", "import sys; print('$HOME')"), 5, 2),
    ]
    for text, problem in [
        ("<!-- doc-test: retries=3 -->\n```\nispace plan\n```\n", "unknown doc-test setting"),
        ("<!-- doc-test -->\nispace plan\n", "just before a fence"),
        ("<!-- doc-test -->\n```\nispace plan > out.txt\n```\n", "without a shell"),
        ("<!-- doc-test -->\n```\nispace ugv --id $ID\n```\n", "without a shell"),
        ("<!-- doc-test -->\n```\npython -m pytest\n```\n", "not re-run"),
        ("```\nispace plan\n", "never closed"),
    ]:
        page.write_text(text, encoding="utf-8")
        with pytest.raises(BadMarker, match=problem):
            commands_in(page, tmp_path)


def test_slugs_are_githubs():
    assert slug(" `bench.hpf`: the field solvers") == "benchhpf-the-field-solvers"
    assert slug(" Safety: what stops the UGV") == "safety-what-stops-the-ugv"
