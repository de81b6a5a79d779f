import json
import subprocess
import sys

import cv2
import numpy as np
import pytest

from camera_sim.camera import render
from camera_sim.scenes import several_boxes
from ispace_cli import main
from shared.gridmap import format_octile_map
from shared.mazes import perfect_maze
from tests import fields


def run_json(capsys, *args):
    assert main(["plan", *args, "--json"]) == 0
    return json.loads(capsys.readouterr().out)


@pytest.fixture
def maze_file(tmp_path):
    path = tmp_path / "maze.map"
    path.write_text(format_octile_map(perfect_maze(20, 20, seed=3)))
    return path


def test_json_report_on_grid_map(capsys, maze_file):
    report = run_json(capsys, str(maze_file), "--goal", "1,1", "--repeat", "3")
    for key in (
        "free_cells",
        "reachable_cells",
        "solve_ms",
        "guidance_success",
        "failures",
        "unreachable_starts",
    ):
        assert key in report
    assert report["free_cells"] == report["reachable_cells"] == report["starts_checked"]
    assert report["guidance_success"] == 1.0
    assert report["failures"] == [] and report["unreachable_starts"] == []
    assert report["solve_ms"] > 0 and report["repeat"] == 3


def test_explicit_starts_and_unreachable(capsys, tmp_path):
    free = np.ones((10, 20), bool)
    free[:, 10] = False
    path = tmp_path / "split.map"
    path.write_text(format_octile_map(free))
    report = run_json(capsys, str(path), "--goal", "5,2", "--starts", "1,1;8,8;5,15")
    assert report["starts_checked"] == 2
    assert report["guidance_success"] == 1.0
    assert report["unreachable_starts"] == [[5, 15]]
    assert report["unreachable_count"] == 1


def test_save_writes_a_field_anyone_can_check(capsys, maze_file, tmp_path):
    out = tmp_path / "field.npz"
    run_json(capsys, str(maze_file), "--goal", "1,1", "--save", str(out))
    data = np.load(out)
    free, goal, log_u = data["free"], tuple(data["goal"]), data["log_u"]
    assert free.dtype == bool and log_u.dtype == np.float64 and goal == (1, 1)
    assert np.all(log_u[~free] == -np.inf) and log_u[goal] == 0.0
    # Harmonic in the 5-point sense at every free cell but the goal, one maximum.
    assert fields.relative_harmonic_residual(log_u, goal).max() < 1e-9
    assert fields.local_maxima(log_u) == [list(goal)]


def test_workspace_image(capsys, tmp_path):
    path = tmp_path / "ws.png"
    cv2.imwrite(str(path), render(several_boxes()))
    report = run_json(capsys, str(path), "--goal", "80,296", "--starts", "216,23;20,160")
    assert report["kind"] == "image"
    assert report["guidance_success"] == 1.0
    assert report["resolution_m"] == pytest.approx(0.0125)


def test_builtin_example_human_output(capsys):
    assert main(["plan", "--starts", "216,23"]) == 0
    out = capsys.readouterr().out
    assert "built-in example" in out and "reached" in out and "100.00 %" in out


@pytest.mark.parametrize(
    ("args", "message"),
    [
        (["missing.map", "--goal", "1,1"], "no such file"),
        (["{dir}", "--goal", "1,1"], "is a directory"),
        (["{garbage}", "--goal", "1,1"], "neither PNG nor JPEG"),
        (["{badmap}", "--goal", "1,1"], "octile"),
        (["{blocked}", "--goal", "1,1"], "no free cell"),
        (["{maze}", "--goal", "0,0"], "blocked cell"),
        (["{maze}", "--goal", "500,1"], "outside"),
        (["{maze}", "--goal", "1,1", "--starts", "1;2"], "--starts"),
        (["{maze}", "--goal", "1,1", "--starts", "0,0"], "blocked cell"),
        (["{maze}", "--goal", "1,1", "--starts", "99,99"], "outside"),
        (["{maze}", "--goal", "1,1", "--repeat", "0"], "--repeat"),
        (["{maze}"], "--goal"),
        (["{truncated}", "--goal", "1,1"], "corrupt"),
    ],
)
def test_bad_input_is_one_clear_line(capsys, tmp_path, maze_file, args, message):
    files = {
        "dir": tmp_path,
        "garbage": tmp_path / "garbage.png",
        "badmap": tmp_path / "bad.map",
        "blocked": tmp_path / "blocked.map",
        "maze": maze_file,
        "truncated": tmp_path / "truncated.png",
    }
    (tmp_path / "garbage.png").write_bytes(b"not an image at all")
    (tmp_path / "bad.map").write_text("type grid\nheight 1\nwidth 1\nmap\n.\n")
    (tmp_path / "blocked.map").write_text(format_octile_map(np.zeros((3, 3), bool)))
    _ok, png = cv2.imencode(".png", render(several_boxes()))
    (tmp_path / "truncated.png").write_bytes(png.tobytes()[:200])
    args = [a.format(**{k: str(v) for k, v in files.items()}) for a in args]
    assert main(["plan", *args]) == 2
    captured = capsys.readouterr()
    err = captured.err.strip()
    assert len(err.splitlines()) == 1 and message in err
    assert "Traceback" not in err and captured.out == ""


def test_real_process_reports_error_without_traceback(tmp_path):
    proc = subprocess.run(
        [sys.executable, "-m", "ispace_cli", "plan", str(tmp_path / "nope.map"), "--goal", "1,1"],
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert proc.returncode == 2
    assert proc.stderr.startswith("ispace plan: error:") and "Traceback" not in proc.stderr


def test_argparse_errors_exit_nonzero():
    with pytest.raises(SystemExit) as exc:
        main(["plan", "x.map", "--goal", "one,two"])
    assert exc.value.code == 2
