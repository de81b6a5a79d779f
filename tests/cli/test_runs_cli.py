"""``ispace runs``: a stored run exported as MCAP and CSV from the command line, read
back and compared with the store."""

from __future__ import annotations

import csv
from pathlib import Path

from ispace_cli import main
from server.store import SAMPLE_COLUMNS, RunStore
from tests.foxglove_decode import read_mcap
from tests.server.test_viz_recording import stored_run


def test_export_a_run_as_mcap_and_csv(tmp_path: Path, capsys) -> None:
    db = tmp_path / "runs.sqlite3"
    store = RunStore(db)
    try:
        run_id = stored_run(store)
        samples = store.samples(run_id)
    finally:
        store.close()
    mcap, table = tmp_path / "run.mcap", tmp_path / "run.csv"
    args = ["runs", "export", str(run_id), "--mcap", str(mcap), "--csv", str(table)]
    assert main([*args, "--db", str(db)]) == 0
    assert f"to {mcap}" in capsys.readouterr().out
    topics = read_mcap(mcap.read_bytes())
    assert len(topics["/ugv/ugv1/pose"]) == len(samples) == 20
    assert [m["seq"] for _, _, m in topics["/ugv/ugv1/command"]] == [s["seq"] for s in samples]
    with table.open() as f:
        rows = list(csv.DictReader(f))
    assert tuple(rows[0]) == SAMPLE_COLUMNS and len(rows) == 20
    assert main(["runs", "list", "--db", str(db)]) == 0
    assert "arrived" in capsys.readouterr().out


def test_refusals_are_one_line(tmp_path: Path, capsys) -> None:
    db = tmp_path / "runs.sqlite3"
    assert main(["runs", "list", "--db", str(db)]) == 2
    assert "no run store" in capsys.readouterr().err
    assert not db.exists()  # never made by asking
    RunStore(db).close()
    assert main(["runs", "export", "9", "--mcap", str(tmp_path / "x"), "--db", str(db)]) == 2
    assert "no run 9" in capsys.readouterr().err
    assert main(["runs", "export", "9", "--db", str(db)]) == 2
    assert "--mcap" in capsys.readouterr().err
