"""What can be checked of the image and the compose files without building them: the
build copies every package and takes its base as an argument, the run store's volume
belongs to the server's user, the compose files say what podman-compose 1.0.3 reads as
docker compose does, the netem override puts its entrypoint before the service, and the
entrypoint gives tc a command line that iproute2 accepts (and stops, with the reason,
when tc refuses). The stack itself is run by docker/smoke.sh (a podman build takes
minutes: docs/operations.md#docker has its measured run)."""

from __future__ import annotations

import os
import re
import shutil
import subprocess
import tomllib
from pathlib import Path

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
ENTRYPOINT = REPO / "docker" / "netem-entrypoint.sh"
SMOKE = REPO / "docker" / "smoke.sh"


def final_stage(dockerfile: str) -> str:
    """The Dockerfile's last stage: what the image is made of (the build stage's
    compiler is not)."""
    return dockerfile[dockerfile.rindex("\nFROM ") :]


def compose(*names: str) -> dict[str, dict]:
    """The services of these compose files, each later file merged onto the earlier
    ones key by key (lists and scalars replaced, mappings merged), as compose does."""

    def merge(base: dict, over: dict) -> dict:
        out = dict(base)
        for key, value in over.items():
            if isinstance(value, dict) and isinstance(out.get(key), dict):
                out[key] = merge(out[key], value)
            else:
                out[key] = value
        return out

    services: dict[str, dict] = {}
    for name in names:
        for service, spec in yaml.safe_load((REPO / name).read_text())["services"].items():
            services[service] = merge(services.get(service, {}), spec)
    return services


def test_the_image_copies_every_package_the_project_installs():
    include = tomllib.loads((REPO / "pyproject.toml").read_text())["tool"]["setuptools"][
        "packages"
    ]["find"]["include"]
    packages = {name.rstrip("*") for name in include}
    copied = set(re.findall(r"^COPY (\w+) \./\1$", (REPO / "Dockerfile").read_text(), re.M))
    assert packages == copied


def test_the_run_store_volume_is_the_servers_users():
    image = final_stage((REPO / "Dockerfile").read_text())
    assert "mkdir -p /data && chown ispace:ispace /data" in image
    assert image.index("chown ispace:ispace /data") < image.index("USER ispace")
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


def test_the_netem_entrypoint_says_why_when_tc_cannot_add_netem(tmp_path):
    """A kernel without sch_netem (this workplace's): tc's own error, then one line that
    names the cause, a non-zero exit, and the service never started without its delay."""
    bin_dir = tmp_path / "bin"
    bin_dir.mkdir()
    tc = bin_dir / "tc"
    tc.write_text('#!/bin/sh\necho "Error: Specified qdisc kind is unknown." >&2\nexit 2\n')
    tc.chmod(0o755)
    out = subprocess.run(
        ["sh", str(ENTRYPOINT), "echo", "service started"],
        env={"PATH": f"{bin_dir}:{os.environ['PATH']}", "NETEM_DELAY": "300ms"},
        capture_output=True,
        text=True,
        timeout=10,
    )
    assert out.returncode != 0
    assert "service started" not in out.stdout
    assert "Specified qdisc kind is unknown" in out.stderr
    assert "netem-entrypoint: tc could not add a netem qdisc (delay 300ms) on eth0" in out.stderr
    assert "sch_netem" in out.stderr and "NET_ADMIN" in out.stderr


@pytest.mark.parametrize("name", ["docker-compose.yml", "docker-compose.netem.yml"])
def test_every_compose_default_is_one_podman_compose_substitutes(name):
    """podman-compose 1.0.3 (Debian's) substitutes ${VAR:-default} only for a default of
    one character or more: ${NETEM_JITTER:-} reached tc as the literal text, and tc
    refused it. A default must not be empty."""
    compose = (REPO / name).read_text()
    assert not re.findall(r"\$\{\w+:?-\}", compose)


def test_the_dockerfile_takes_its_base_as_a_build_argument():
    dockerfile = (REPO / "Dockerfile").read_text()
    froms = re.findall(r"^FROM (.*)$", dockerfile, re.M)
    assert dockerfile.index("ARG BASE=python:3.11-slim\n") < dockerfile.index("\nFROM ")
    assert froms and all(f.split()[0] == "${BASE}" for f in froms)
    for spec in compose("docker-compose.yml").values():
        assert spec["build"]["args"]["BASE"] == "${ISPACE_BASE:-python:3.11-slim}"


def test_the_image_runs_from_its_own_venv_on_any_base():
    """A debootstrap base has Debian's python3 and neither `python` nor `pip`: the
    image's python, pip and ispace are a venv's, first on a PATH that does not lean on
    the base's (an imported base image has none)."""
    dockerfile = (REPO / "Dockerfile").read_text()
    assert "python3 -m venv /opt/venv" in dockerfile
    for stage in dockerfile.split("\nFROM ")[1:]:
        assert re.search(r"PATH=/opt/venv/bin:/usr/local/sbin:\S*/usr/bin:", stage)
        assert "$PATH" not in stage
    image = final_stage(dockerfile)
    assert "COPY --from=build /opt/venv /opt/venv" in image
    assert "iproute2" in image and "g++" not in image


def test_the_compose_health_checks_are_shell_commands():
    """podman-compose 1.0.3 joins a ["CMD", ...] test into a broken shell line (its
    issue #23): every check there read `unhealthy`. CMD-SHELL means the same to both."""
    checks = [
        spec["healthcheck"]["test"]
        for spec in compose("docker-compose.yml").values()
        if "healthcheck" in spec
    ]
    assert len(checks) == 2
    for test in checks:
        assert test[0] == "CMD-SHELL" and len(test) == 2 and test[1].startswith("python -c ")


def test_the_netem_override_puts_its_entrypoint_before_each_service():
    """Merged onto the stack, the override keeps each service's command (the entrypoint
    execs it after tc), and gives tc what it needs: root, NET_ADMIN, the delay."""
    plain = compose("docker-compose.yml")
    merged = compose("docker-compose.yml", "docker-compose.netem.yml")
    assert set(merged) == set(plain)
    for name in ("server", "camera"):
        service = merged[name]
        assert service["entrypoint"] == ["netem-entrypoint"]
        assert service["command"] == plain[name]["command"]
        assert service["command"][0] == "ispace"
        assert service["user"] == "root" and service["cap_add"] == ["NET_ADMIN"]
        assert service["environment"]["ISPACE_TOKEN"] == plain[name]["environment"]["ISPACE_TOKEN"]
        assert set(service["environment"]) >= {"NETEM_DELAY", "NETEM_JITTER"}
    assert "entrypoint" not in merged["ugv"]


def test_the_smoke_script_is_an_executable_bash_script():
    assert os.access(SMOKE, os.X_OK)
    text = SMOKE.read_text()
    assert text.startswith("#!/usr/bin/env bash\n") and "\nset -euo pipefail\n" in text
    subprocess.run(["bash", "-n", str(SMOKE)], check=True, timeout=10)
    help_text = subprocess.run(
        [str(SMOKE), "--help"], capture_output=True, text=True, check=True, timeout=10
    ).stdout
    assert "--netem" in help_text and "ISPACE_BASE" in help_text
    refused = subprocess.run([str(SMOKE), "--nope"], capture_output=True, text=True, timeout=10)
    assert refused.returncode == 2 and "unknown argument --nope" in refused.stderr


@pytest.mark.parametrize("script", [SMOKE, ENTRYPOINT], ids=lambda p: p.name)
def test_the_docker_scripts_pass_shellcheck(script):
    if shutil.which("shellcheck") is None:
        pytest.skip("shellcheck is not installed (apt-get install shellcheck)")
    subprocess.run(["shellcheck", str(script)], check=True, timeout=30)
