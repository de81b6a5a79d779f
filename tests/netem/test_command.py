"""The ``ispace netem`` command line, and what the netem package may import."""

from __future__ import annotations

import argparse
import ast
import os
import re
import select
import signal
import subprocess
import sys
from pathlib import Path

import httpx
import pytest

from netem import command as netem_command
from shared.delay import DelaySpec
from shared.errors import InvalidParameter

REPO = Path(__file__).resolve().parents[2]
OTHER_PACKAGES = {"server", "experiments", "ugv_client", "camera_sim", "bench", "tests"}


def parse_cli(*argv: str) -> argparse.Namespace:
    parser = argparse.ArgumentParser(prog="ispace")
    netem_command.register(parser.add_subparsers(dest="command", required=True))
    return parser.parse_args(["netem", "--upstream", "127.0.0.1:9", *argv])


def test_cli_options_build_both_directions() -> None:
    args = parse_cli(
        "--delay=150ms",
        "--jitter=20ms",
        "--correlation=25%",
        "--distribution=normal",
        "--rate=1mbit",
        "--loss=1%",
        "--reverse-delay=50ms",
        "--reverse-rate=none",
    )
    assert args.run is netem_command.run_command
    config = netem_command.config_from_args(args)
    forward, reverse = config.client_to_upstream, config.upstream_to_client
    assert forward.delay == DelaySpec(
        delay_s=0.15, jitter_s=0.02, correlation=0.25, distribution="normal"
    )
    assert forward.rate_bps == 125_000.0 and forward.loss == pytest.approx(0.01)
    assert reverse.delay.delay_s == 0.05 and reverse.delay.jitter_s == 0.02
    assert reverse.delay.distribution == "normal" and reverse.rate_bps is None
    assert reverse.loss == forward.loss and reverse.loss_stall_s == 0.2
    symmetric = netem_command.config_from_args(parse_cli("--delay=40ms"))
    assert symmetric.client_to_upstream == symmetric.upstream_to_client


@pytest.mark.parametrize(
    ("argv", "mention"),
    [
        (["--delay=-5ms"], "negative"),
        (["--distribution=gaussian"], "distribution"),
        (["--reverse-distribution=x"], "distribution"),
        (["--loss=2"], "percentage"),
        (["--reverse-jitter=61s"], "jitter_s"),
        (["--rate=fast"], "rate"),
    ],
)
def test_cli_rejects_bad_options(argv: list[str], mention: str) -> None:
    with pytest.raises(InvalidParameter, match=mention):
        netem_command.config_from_args(parse_cli(*argv))


def test_cli_prints_addresses_serves_control_and_stops_on_ctrl_c() -> None:
    command = [sys.executable, "-m", "netem.command", "--upstream", "127.0.0.1:9"]
    process = subprocess.Popen(
        [*command, "--delay", "30ms", "--reverse-delay", "10ms"],
        cwd=REPO,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        env={**os.environ, "PYTHONUNBUFFERED": "1"},
    )
    try:
        assert process.stdout is not None
        ready, _, _ = select.select([process.stdout], [], [], 20.0)
        assert ready, "the command printed nothing"
        line = process.stdout.readline()
        match = re.search(r"listening on 127\.0\.0\.1:(\d+) .* control (http://\S+)", line)
        assert match, line
        shown = httpx.get(match.group(2), timeout=5.0).json()
        assert shown["client_to_upstream"]["delay"]["delay_s"] == 0.03
        assert shown["upstream_to_client"]["delay"]["delay_s"] == 0.01
        process.send_signal(signal.SIGINT)
        assert process.wait(timeout=5.0) == 130
        assert process.stderr is not None and "Traceback" not in process.stderr.read()
    finally:
        if process.poll() is None:
            process.kill()
            process.wait(timeout=5.0)
        for stream in (process.stdout, process.stderr):
            if stream is not None:
                stream.close()


def test_the_netem_package_imports_only_shared_and_third_party() -> None:
    for path in sorted((REPO / "netem").rglob("*.py")):
        tree = ast.parse(path.read_text(), filename=str(path))
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names = {alias.name.split(".")[0] for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
                names = {node.module.split(".")[0]}
            else:
                continue
            assert not names & OTHER_PACKAGES, (path.name, names)


def test_help_loads_neither_the_http_stack_nor_other_packages() -> None:
    # -X importtime lists every module imported, on stderr.
    done = subprocess.run(
        [sys.executable, "-X", "importtime", "-m", "netem.command", "--help"],
        cwd=REPO,
        capture_output=True,
        text=True,
        timeout=60,
        check=True,
    )
    assert "--upstream" in done.stdout
    loaded = {line.rsplit("|", 1)[-1].strip() for line in done.stderr.splitlines()}
    roots = {name.split(".")[0] for name in loaded}
    assert not roots & (OTHER_PACKAGES | {"matplotlib", "fastapi", "uvicorn", "numba"})
