"""What a new user meets at the command line: help that says what each command does,
one-line refusals of bad options, and defaults that agree with the server."""

from __future__ import annotations

import argparse
import json

import cv2
import numpy as np
import pytest

import ispace_cli
from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from ispace_cli import main
from shared.gridmap import format_octile_map
from shared.mazes import perfect_maze


def parser_of(name: str) -> argparse.ArgumentParser:
    """The parser of one subcommand, as ``ispace NAME`` builds it."""
    parser = ispace_cli.build_parser(name)
    sub = next(a for a in parser._actions if isinstance(a, argparse._SubParsersAction))
    return sub.choices[name]


def one_error_line(capsys, command: str) -> str:
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1, err
    assert err.startswith(f"ispace {command}: error:") and "Traceback" not in err
    return err


@pytest.mark.parametrize("name", list(ispace_cli.COMMANDS))
def test_every_command_has_a_description_and_every_option_a_help(name):
    parser = parser_of(name)
    assert parser.description, f"ispace {name} --help has no description"
    undocumented = [
        action.dest for action in parser._actions if not action.help and action.dest != "help"
    ]
    assert not undocumented, f"ispace {name}: options without help: {undocumented}"


def test_server_help_names_the_token_and_the_default_store():
    from server.settings import ServerSettings

    text = parser_of("server").format_help()
    assert "ISPACE_TOKEN" in text
    assert str(ServerSettings.model_fields["db_path"].default) in text
    assert "ISPACE_SERVER_DB_PATH" in text


def test_the_top_level_help_lists_every_command_without_loading_it(capsys):
    with pytest.raises(SystemExit) as exc:
        main(["--help"])
    assert exc.value.code == 0
    out = capsys.readouterr().out
    for name, command in ispace_cli.COMMANDS.items():
        assert name in out and command.help.split()[0] in out


# -- server URLs ---------------------------------------------------------------------
@pytest.mark.parametrize("command", ["ugv", "camera"])
@pytest.mark.parametrize(
    ("url", "says"),
    [
        ("127.0.0.1:8010", "did you mean ws://127.0.0.1:8010"),
        ("localhost", "with a scheme"),
        ("ftp://127.0.0.1:8010", "'ftp' is not one of ws, wss, http or https"),
        ("ws://", "no host"),
        ("ws://127.0.0.1:99999", "port"),
    ],
)
def test_a_bad_server_url_is_one_line(capsys, command, url, says):
    assert main([command, "--server", url]) == 2
    assert says in one_error_line(capsys, command)


@pytest.mark.parametrize(
    ("url", "base"),
    [
        ("http://127.0.0.1:8010", "ws://127.0.0.1:8010"),
        ("https://example.org/ispace/", "wss://example.org/ispace"),
        ("ws://127.0.0.1:8010/", "ws://127.0.0.1:8010"),
        ("wss://h:1", "wss://h:1"),
    ],
)
def test_http_server_urls_mean_their_websocket(url, base):
    from camera_sim.process import CameraSettings
    from ugv_client.process import UGVSettings

    assert UGVSettings(server=url).server == base
    assert CameraSettings(server=url).server == base


def test_the_camera_refuses_a_bad_truth_url(capsys):
    assert main(["camera", "--ugv-truth", "127.0.0.1:8001"]) == 2
    assert "--ugv-truth" in one_error_line(capsys, "camera")


# -- camera --save-frame ---------------------------------------------------------------
def test_save_frame_writes_the_empty_workspace_and_exits(capsys, tmp_path):
    out = tmp_path / "workspace.png"
    assert main(["camera", "--scene", "mixed-shapes", "--save-frame", str(out)]) == 0
    assert f"wrote {out}" in capsys.readouterr().out
    saved = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    # What the camera process sees of the empty workspace, pixel for pixel (PNG is
    # lossless): the image the server's map should come from.
    assert np.array_equal(saved, Camera(scene_by_name("mixed-shapes")).frame(None))


def test_a_scenarios_empty_workspace_has_no_movers_in_it(capsys, tmp_path):
    from camera_sim.scenes import SCENARIO_DIR

    out = tmp_path / "crossing.png"
    scenario = SCENARIO_DIR / "crossing.json"
    assert main(["camera", "--scenario", str(scenario), "--save-frame", str(out)]) == 0
    saved = cv2.imread(str(out), cv2.IMREAD_UNCHANGED)
    scene = scene_by_name("crossing")
    assert scene.movers  # the box door is in view at t = 0, but not in the upload
    assert np.array_equal(saved, Camera(scene).empty_frame())
    assert not np.array_equal(saved, Camera(scene).frame(None, 0.0))
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x", "movers": [{"disc": 0.2, "path": [[1, 0, 0], [0, 1, 1]]}]}')
    assert main(["camera", "--scenario", str(bad), "--save-frame", str(out)]) == 2
    assert "movers[0].path" in capsys.readouterr().err


def test_save_frame_as_jpeg_and_refusals(capsys, tmp_path):
    assert main(["camera", "--save-frame", str(tmp_path / "w.jpg")]) == 0
    assert (tmp_path / "w.jpg").read_bytes()[:2] == b"\xff\xd8"
    capsys.readouterr()
    assert main(["camera", "--save-frame", str(tmp_path / "w.gif")]) == 2
    assert ".png, .jpg or .jpeg" in one_error_line(capsys, "camera")
    assert main(["camera", "--save-frame", str(tmp_path / "no" / "w.png")]) == 2
    assert "cannot be written" in one_error_line(capsys, "camera")
    assert main(["camera", "--scene", "nowhere", "--save-frame", str(tmp_path / "x.png")]) == 2
    assert "unknown scene" in one_error_line(capsys, "camera")


# -- demo: the goal is checked before anything starts --------------------------------------
@pytest.mark.parametrize(
    ("goal", "says"),
    [
        ("99,99", "off the 4.00 x 3.00 m map"),
        ("0.7,2.3", "inside an obstacle"),  # the centre of several-boxes' first box
        ("1,x", "must be X,Y"),
        ("nan,1", "finite"),
    ],
)
def test_demo_refuses_a_bad_goal_before_starting_anything(capsys, monkeypatch, goal, says):
    import experiments.launcher

    def never(*args, **kwargs):
        raise AssertionError("the demo started its processes before checking the goal")

    monkeypatch.setattr(experiments.launcher, "LocalSystem", never)
    assert main(["demo", "--scene", "several-boxes", "--goal", goal]) == 2
    assert says in one_error_line(capsys, "demo")


def test_demo_takes_a_scenario_and_checks_it_first(capsys, monkeypatch, tmp_path):
    import experiments.launcher

    started = []

    class Recorded:
        def __init__(self, scene, delay_s, jitter_s, scenario=None):
            started.append((scene, scenario))
            raise RuntimeError("recorded")  # stop here: no processes in this test

    monkeypatch.setattr(experiments.launcher, "LocalSystem", Recorded)
    bad = tmp_path / "bad.json"
    bad.write_text('{"name": "x", "ugvs": [{"id": "u", "start": [1, 1, 0], "goal": [9, 9]}]}')
    assert main(["demo", "--scenario", str(bad)]) == 2  # the goal is off the map
    assert "off the 4.00 x 3.00 m map" in one_error_line(capsys, "demo")
    assert not started
    from camera_sim.scenes import SCENARIO_DIR

    path = SCENARIO_DIR / "patrol.json"
    with pytest.raises(RuntimeError, match="recorded"):
        main(["demo", "--scenario", str(path)])
    ((scene, scenario),) = started
    assert scene.name == "patrol" and scene.movers and scenario == path


def test_demo_accepts_the_scenes_own_goals():
    from camera_sim.scenes import SCENES
    from experiments.demo_command import check_goal

    for name in SCENES:
        scene = scene_by_name(name)
        check_goal(scene, scene.goal_xy)


# -- simulate runs the server's loop by default --------------------------------------------
def test_simulate_defaults_to_the_servers_gsm():
    from experiments.runner import GSM_VARIANTS
    from server.settings import ServerSettings

    defaults = ServerSettings()
    action = next(a for a in parser_of("simulate")._actions if a.dest == "gsm")
    assert action.default == "gsm+predict"
    assert GSM_VARIANTS[action.default] == (defaults.gsm, defaults.predict)
    assert set(action.choices) == {"off", *GSM_VARIANTS}


# -- plan: cells and meters ----------------------------------------------------------------
def plan_json(capsys, *args: str) -> dict:
    assert main(["plan", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


def test_plan_goal_xy_is_in_meters(capsys, tmp_path):
    scene = scene_by_name("several-boxes")
    geo = scene.geometry
    start = "{},{}".format(*geo.cell_of(*geo.world_to_pixel(*scene.start_xy)))
    default = plan_json(capsys, "--starts", start)
    x, y = scene.goal_xy
    assert plan_json(capsys, "--goal-xy", f"{x},{y}", "--starts", start)["goal"] == default["goal"]
    image = tmp_path / "ws.png"
    cv2.imwrite(str(image), Camera(scene).frame(None))
    by_xy = plan_json(capsys, str(image), "--goal-xy", f"{x},{y}", "--starts", start)
    goal_cell = ",".join(map(str, by_xy["goal"]))
    by_cell = plan_json(capsys, str(image), "--goal", goal_cell, "--starts", start)
    assert by_xy["goal"] == by_cell["goal"] == default["goal"]
    # The cell's centre is the point, within half a cell.
    cx, cy = geo.pixel_to_world(*by_xy["goal"])
    half = geo.resolution_m / 2 + 1e-9
    assert abs(cx - x) <= half and abs(cy - y) <= half


def test_plan_goal_xy_refusals(capsys, tmp_path):
    maze = tmp_path / "maze.map"
    maze.write_text(format_octile_map(perfect_maze(10, 10, seed=1)))
    assert main(["plan", str(maze), "--goal-xy", "1,1"]) == 2
    assert "a .map file has none" in one_error_line(capsys, "plan")
    assert main(["plan", "--goal-xy", "9,9"]) == 2
    assert "off the" in one_error_line(capsys, "plan")
    with pytest.raises(SystemExit):
        main(["plan", "--goal", "1,1", "--goal-xy", "1,1"])
    assert "not allowed with" in capsys.readouterr().err
    text = parser_of("plan").format_help()
    assert "ROW,COL" in text and "meters" in text


# -- calibrate-gsm does not overwrite the packaged table by default -------------------
def test_calibrate_gsm_writes_to_the_current_folder_by_default(capsys, tmp_path):
    from experiments.calibrate_gsm import TABLE

    out = next(a for a in parser_of("calibrate-gsm")._actions if a.dest == "out")
    assert not out.default.is_absolute() and out.default.name == "gsm_table.json"
    assert out.default.resolve() != TABLE.resolve()
    assert str(TABLE) in out.help  # the packaged one is named, to be given explicitly
    assert main(["calibrate-gsm", "--out", str(tmp_path / "no" / "t.json")]) == 2
    assert "does not exist" in one_error_line(capsys, "calibrate-gsm")
