"""What can be checked of the image and the compose files without a Docker engine:
the build copies every package, the run store's volume belongs to the server's user,
and the netem entrypoint gives tc a command line that iproute2 accepts."""

from __future__ import annotations

import os
import re
import subprocess
import tomllib
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
ENTRYPOINT = REPO / "docker" / "netem-entrypoint.sh"


def test_the_image_copies_every_package_the_project_installs():
    include = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"
    ]["find"]["include"]
    packages = {name.rstrip("*") for name in include}
    copied = set(re.findall(r"^COPY (\w+) \./\1$", (REPO / "Dockerfile").read_text(), re.M))
    assert packages == copied


def test_the_run_store_volume_is_the_servers_users():
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "mkdir -p /data && chown ispace:ispace /data" in dockerfile
    assert dockerfile.index("chown ispace:ispace /data") < dockerfile.index("USER ispace")
    compose = (REPO / "docker-compose.yml").read_text()
    assert "ISPACE_SERVER_DB_PATH: /data/" in compose and "- runs:/data" in compose


def run_entrypoint(tmp_path: Path, **env: str) -> list[str]:
    """The tc command line the entrypoint runs (a stand-in tc records it), after which
    it must exec the service's command."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    tc = bin_dir / "tc"
    tc.write_text(f'#!/bin/sh\necho "$@" > {tmp_path / "tc.args"}\n')
    tc.chmod(0o755)
    out = subprocess.run(
        ["sh", str(ENTRYPOINT), "echo", "service started"],
        env={"PATH": f"{bin_dir}:{os.environ['PATH']}", **env},
        capture_output=True,
        text=True,
        check=True,
        timeout=10,
    )
    assert out.stdout.strip() == "service started"
    return (tmp_path / "tc.args").read_text().split()


def iproute2_accepts(args: list[str]) -> bool:
    """iproute2's rule for netem (q_netem.c): a distribution needs a latency and a jitter."""
    assert args[:6] == ["qdisc", "add", "dev", "eth0", "root", "netem"]
    rest = args[6:]
    if "distribution" not in rest:
        return True
    delay = rest[rest.index("delay") + 1 :]
    return len(delay) >= 2 and delay[1] != "distribution"


@pytest.mark.parametrize(
    ("env", "tail"),
    [
        ({}, ["delay", "150ms"]),
        ({"NETEM_DELAY": "300ms", "NETEM_JITTER": "0ms"}, ["delay", "300ms"]),
        (
            {"NETEM_DELAY": "300ms", "NETEM_JITTER": "20ms"},
            ["delay", "300ms", "20ms", "distribution", "normal"],
        ),
    ],
)
def test_the_netem_entrypoint_gives_tc_a_command_it_accepts(tmp_path, env, tail):
    args = run_entrypoint(tmp_path, **env)
    assert args[6:] == tail and iproute2_accepts(args)


def test_the_netem_compose_file_uses_the_entrypoint():
    compose = (REPO / "docker-compose.netem.yml").read_text()
    assert compose.count('entrypoint: ["netem-entrypoint"]') == 2
    assert "distribution normal" not in compose.split("services:")[1]
    assert (
        "COPY docker/netem-entrypoint.sh /usr/local/bin/netem-entrypoint"
        in (REPO / "Dockerfile").read_text()
    )
