"""A file a command is to write (issue 24): a path that cannot be written is refused
before the work, in one line, and a write that fails (a full disk: ``/dev/full``) is one
line too, never a traceback."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

from ispace_cli import main


def one_error_line(capsys, command: str) -> str:
    err = capsys.readouterr().err.strip()
    assert len(err.splitlines()) == 1, err
    assert "Traceback" not in err and f"ispace {command}" in err, err
    return err


def refused_by_argparse(capsys, argv: list[str], option: str) -> str:
    with pytest.raises(SystemExit) as info:
        main(argv)
    assert info.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err and option in err, err
    return err


def never_runs(monkeypatch, module: str, name: str) -> None:
    import importlib

    def fail(*args, **kwargs):
        raise AssertionError(f"{module}.{name} ran before the output path was checked")

    monkeypatch.setattr(importlib.import_module(module), name, fail)


@pytest.mark.parametrize(
    ("where", "says"),
    [
        ("{tmp}/no/such/dir/out.png", "does not exist"),
        ("{tmp}", "is a directory"),
    ],
)
def test_simulate_plot_path_is_checked_before_the_run(capsys, monkeypatch, tmp_path, where, says):
    never_runs(monkeypatch, "experiments.harness", "run")
    path = where.format(tmp=tmp_path)
    err = refused_by_argparse(capsys, ["simulate", "--plot", path], "--plot")
    assert says in err


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_simulate_plot_to_a_full_disk_is_one_line(capsys):
    assert main(["simulate", "--max-time", "0.5", "--plot", "/dev/full"]) == 2
    assert "/dev/full" in one_error_line(capsys, "simulate")


def test_a_folder_that_cannot_be_written_is_refused(capsys, tmp_path):
    locked = tmp_path / "locked"
    locked.mkdir()
    locked.chmod(0o500)
    try:
        if os.access(locked, os.W_OK):
            pytest.skip("running as a user who may write anywhere (root)")
        err = refused_by_argparse(capsys, ["simulate", "--plot", str(locked / "p.png")], "--plot")
        assert "cannot write" in err
    finally:
        locked.chmod(0o700)


def test_plan_save_path_is_checked_before_the_solve(capsys, monkeypatch, tmp_path):
    never_runs(monkeypatch, "experiments.plan_command", "solve_timed")
    refused_by_argparse(capsys, ["plan", "--save", str(tmp_path / "no" / "f.npz")], "--save")
    refused_by_argparse(capsys, ["plan", "--save", str(tmp_path)], "--save")


def test_calibrate_gsm_runs_path_is_checked_before_the_sweep(capsys, tmp_path):
    argv = ["calibrate-gsm", "--runs", str(tmp_path / "no" / "runs.csv")]
    refused_by_argparse(capsys, argv, "--runs")


# -- ispace runs export ----------------------------------------------------------------
@pytest.fixture
def store_with_a_run(tmp_path: Path) -> Path:
    from server.store import RunStore
    from tests.server.test_viz_recording import stored_run

    db = tmp_path / "runs.sqlite3"
    store = RunStore(db)
    try:
        assert stored_run(store) == 1
    finally:
        store.close()
    return db


def test_runs_export_to_a_missing_folder_is_refused_before_the_export(
    capsys, monkeypatch, tmp_path, store_with_a_run
):
    never_runs(monkeypatch, "server.viz.recording", "mcap_chunks")
    never_runs(monkeypatch, "server.run_formats", "csv_chunks")
    db = str(store_with_a_run)
    for option in ("--mcap", "--csv"):
        argv = ["runs", "export", "1", option, str(tmp_path / "no" / "dir" / "x"), "--db", db]
        code = _code(argv)
        assert code == 2
        err = capsys.readouterr().err
        assert "Traceback" not in err and "no" in err and len(err.strip().splitlines()) == 1


@pytest.mark.skipif(not os.path.exists("/dev/full"), reason="no /dev/full")
def test_runs_export_to_a_full_disk_is_one_line(capsys, store_with_a_run):
    db = str(store_with_a_run)
    for option in ("--csv", "--mcap"):
        assert _code(["runs", "export", "1", option, "/dev/full", "--db", db]) == 2
        assert "/dev/full" in one_error_line(capsys, "runs")


def _code(argv: list[str]) -> int:
    try:
        return main(argv)
    except SystemExit as done:
        return int(done.code or 0)


def test_calibrate_gsm_out_that_is_a_folder_is_refused_before_the_sweep(
    capsys, monkeypatch, tmp_path
):
    never_runs(monkeypatch, "experiments.runner", "run_specs")
    assert main(["calibrate-gsm", "--out", str(tmp_path)]) == 2
    assert "is a directory" in one_error_line(capsys, "calibrate-gsm")
