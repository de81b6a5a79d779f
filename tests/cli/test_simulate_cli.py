import json

import cv2
import pytest

from camera_sim.camera import Camera
from camera_sim.scenes import scene_by_name
from ispace_cli import main


def test_json_metrics(capsys):
    assert main(["simulate", "--scene", "mixed-shapes", "--delay", "0.3", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in (
        "arrived",
        "collided",
        "time_s",
        "path_length_m",
        "distance_error_cm",
        "min_clearance_cm",
        "final_state",
        "wall_s",
    ):
        assert key in out
    assert out["arrived"] and not out["collided"]
    assert set(out["distance_error_cm"]) == {"mean", "median", "max"}


def test_plot_and_fixed_lookahead(capsys, tmp_path):
    png = tmp_path / "run.png"
    code = main(
        [
            "simulate",
            "--scene",
            "few-large",
            "--lookahead",
            "fixed:8",
            "--max-time",
            "6",
            "--plot",
            str(png),
        ]
    )
    assert code == 0 and png.stat().st_size > 10_000
    assert "look-ahead fixed:8" in capsys.readouterr().out


def test_user_workspace_with_truth_mask(capsys, tmp_path):
    scene = scene_by_name("several-boxes")
    cv2.imwrite(str(tmp_path / "ws.png"), Camera(scene).frame(None))
    cv2.imwrite(str(tmp_path / "mask.png"), scene.truth_mask().astype("uint8") * 255)
    code = main(
        [
            "simulate",
            "--workspace",
            str(tmp_path / "ws.png"),
            "--truth-mask",
            str(tmp_path / "mask.png"),
            "--start",
            "0.3,0.3,0",
            "--goal",
            "1.0,0.4",
            "--json",
        ]
    )
    assert code == 0
    assert json.loads(capsys.readouterr().out)["arrived"]


def test_a_scenario_file_runs_with_the_live_worlds_keys(capsys, tmp_path):
    from experiments.catalog.moving import door

    path = tmp_path / "door.json"
    path.write_text(json.dumps(door()))
    assert main(["simulate", "--scenario", str(path), "--json", "--max-time", "40"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in ("collided", "struck", "min_clearance_cm", "replans", "blocked_s", "final_state"):
        assert key in out
    assert set(out["replan_ms"]) == {"p50", "p95", "max"}
    assert out["final_state"] == "arrived" and out["blocked_s"] > 0 and out["replans"] > 0
    # The baseline: the map of the empty workspace alone drives into the shut door.
    assert main(["simulate", "--scenario", str(path), "--json", "--static-map"]) == 0
    static = json.loads(capsys.readouterr().out)
    assert static["collided"] and static["final_state"] == "collided"
    assert static["replans"] == 0 and static["replan_ms"]["p95"] is None


def test_a_bad_scenario_is_refused_naming_the_key(capsys, tmp_path):
    path = tmp_path / "bad.json"
    path.write_text(json.dumps({"name": "x", "ugvs": [{"id": "u", "start": [1, 1, 0]}]}))
    assert main(["simulate", "--scenario", str(path)]) == 2
    err = capsys.readouterr().err
    assert "ugvs[0].goal" in err and "Traceback" not in err


def test_unreachable_is_a_final_state(capsys):
    assert main(["simulate", "--scene", "barrier", "--json"]) == 0
    assert json.loads(capsys.readouterr().out)["final_state"] == "unreachable"


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["--goal", "5,1"], "off the"),
        (["--goal", "0.7,2.3"], "inside an obstacle"),
        (["--start", "0.7,2.3,0"], "overlap"),
        (["--start", "9,9,0"], "off the"),
        (["--lookahead", "fixed:0"], "--lookahead"),
        (["--scene", "moon"], "unknown scene"),
        (["--workspace", "nope.png", "--start", "1,1,0", "--goal", "2,2"], "no such file"),
        (["--workspace", "x.png"], "required"),
    ],
)
def test_bad_input(capsys, args, message):
    assert main(["simulate", *args]) == 2
    err = capsys.readouterr().err
    assert message in err and "Traceback" not in err
