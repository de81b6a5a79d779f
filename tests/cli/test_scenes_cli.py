"""The built-in scenes at the command line (issue 24): one list of them everywhere,
``--scenario`` takes a built-in name as well as a file, ``ispace demo --scene
fleet-swap`` drives the whole fleet, and a scenario the system would fail on later is
refused at once, in one line."""

from __future__ import annotations

import argparse
import json
import re

import pytest

import ispace_cli
from ispace_cli import main


def help_of(name: str) -> str:
    parser = ispace_cli.build_parser(name)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return " ".join(sub.choices[name].format_help().split())


def one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"ispace {command}: error:") and "Traceback" not in err
    return err


def all_scenes() -> tuple[str, ...]:
    from camera_sim.scene_files import ALL_SCENES, FLEET_SCENES, SCENES

    assert set(ALL_SCENES) == set(SCENES) | set(FLEET_SCENES)
    return ALL_SCENES


@pytest.mark.parametrize("command", ["simulate", "demo", "camera"])
def test_help_and_the_unknown_scene_error_list_the_same_scenes(command, capsys):
    said = help_of(command)
    for name in all_scenes():
        assert re.search(rf"\b{re.escape(name)}\b", said), (command, name)
    from camera_sim.scenes import builtin_scenario
    from shared.errors import InvalidParameter

    with pytest.raises(InvalidParameter) as info:
        builtin_scenario("moon")
    listed = str(info.value).split("built-in scenes: ", 1)[1].split(", ")
    assert tuple(listed) == all_scenes()


@pytest.mark.parametrize("command", ["simulate", "demo", "camera"])
def test_scenario_help_says_it_takes_a_built_in_name_and_where_the_files_are(command):
    from camera_sim.scene_files import SCENARIO_DIR

    said = help_of(command)
    # argparse may wrap a long path anywhere: compare without the spaces it put in.
    assert "built-in" in said and str(SCENARIO_DIR) in said.replace(" ", "")


def test_simulate_takes_a_built_in_scenarios_name(capsys):
    assert main(["simulate", "--scenario", "patrol", "--max-time", "1", "--json"]) == 0
    assert "final_state" in json.loads(capsys.readouterr().out)


def test_a_file_of_that_name_comes_first(capsys, tmp_path, monkeypatch):
    from camera_sim.scene_files import scenario_file

    monkeypatch.chdir(tmp_path)
    assert scenario_file("patrol").name == "patrol.json"  # the built-in one
    (tmp_path / "patrol").write_text("{}")
    assert str(scenario_file("patrol")) == "patrol"  # the user's own file


def test_an_unknown_scenario_names_the_built_in_ones_and_their_folder(capsys):
    from camera_sim.scene_files import SCENARIO_DIR

    with pytest.raises(SystemExit) as info:
        main(["simulate", "--scenario", "nowhere-at-all"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "no such file" in err and "patrol" in err and str(SCENARIO_DIR) in err


def test_the_camera_takes_a_built_in_scenarios_name(capsys, tmp_path):
    out = tmp_path / "patrol.png"
    assert main(["camera", "--scenario", "patrol", "--save-frame", str(out)]) == 0
    assert out.is_file() and "patrol" in capsys.readouterr().out


class Recorded(Exception):
    pass


def record_launch(monkeypatch) -> list[dict[str, object]]:
    import experiments.launcher

    started: list[dict[str, object]] = []

    class System:
        def __init__(self, scene, delay_s, jitter_s, scenario=None, ugvs=None):
            started.append({"scene": scene, "scenario": scenario, "ugvs": ugvs})
            raise Recorded  # stop here: no processes in this test

    monkeypatch.setattr(experiments.launcher, "LocalSystem", System)
    return started


def test_demo_of_a_fleet_scene_drives_every_ugv(monkeypatch):
    started = record_launch(monkeypatch)
    with pytest.raises(Recorded):
        main(["demo", "--scene", "fleet-swap"])
    (launch,) = started
    ugvs = launch["ugvs"]
    assert ugvs is not None and [u.ugv_id for u in ugvs] == ["ugv1", "ugv2", "ugv3", "ugv4"]


def test_demo_takes_a_built_in_scenarios_name(monkeypatch):
    from camera_sim.scene_files import SCENARIO_DIR

    started = record_launch(monkeypatch)
    with pytest.raises(Recorded):
        main(["demo", "--scenario", "patrol"])
    (launch,) = started
    assert launch["scenario"] == SCENARIO_DIR / "patrol.json" and launch["ugvs"] is None


def test_a_fleet_too_coarse_for_markers_is_refused_before_anything_starts(
    capsys, monkeypatch, tmp_path
):
    from camera_sim.scene_files import FLEET_DIR

    started = record_launch(monkeypatch)
    spec = json.loads((FLEET_DIR / "fleet-swap.json").read_text())
    path = tmp_path / "coarse.json"
    path.write_text(json.dumps({**spec, "pixels": [320, 240]}))
    for command in ("demo", "simulate"):
        assert main([command, "--scenario", str(path)]) == 2
        assert "too coarse for markers" in one_error_line(capsys, command)
    assert not started


@pytest.mark.parametrize("heading", ["1e308", "-1e308", "361"])
def test_simulate_refuses_a_start_heading_beyond_a_turn(capsys, heading):
    with pytest.raises(SystemExit) as info:
        main(["simulate", "--start", f"0.3,0.3,{heading}", "--goal", "3,2"])
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "--start" in err and "360" in err and "Traceback" not in err
