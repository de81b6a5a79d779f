"""``ispace runs``: a stored run exported as MCAP and CSV from the command line, read
back and compared with the store."""

from __future__ import annotations

import csv
import json
from collections.abc import Iterator
from pathlib import Path
from typing import Any

import pytest

import server.viz.recording as recording
from ispace_cli import main
from server.run_reader import SAMPLE_COLUMNS
from server.store import RunStore
from tests.foxglove_decode import read_mcap
from tests.server.test_viz_recording import long_run, stored_run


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


def test_a_listing_only_reads(tmp_path: Path, capsys) -> None:
    """``ispace runs list --db EMPTYFILE`` rewrote the file into a store."""
    empty, junk = tmp_path / "empty", tmp_path / "junk.sqlite3"
    empty.write_bytes(b"")
    junk.write_bytes(b"not a database" * 100)
    for path in (empty, junk):
        before = path.read_bytes()
        for args in (["list"], ["export", "1", "--csv", str(tmp_path / "x.csv")]):
            assert main(["runs", *args, "--db", str(path)]) == 2
            err = capsys.readouterr().err
            assert err.count("\n") == 1 and f"{path} is not a run store" in err
        assert path.read_bytes() == before
    assert not (tmp_path / "x.csv").exists()
    # A store is listed without a byte of it changed.
    db = tmp_path / "runs.sqlite3"
    store = RunStore(db)
    stored_run(store)
    store.close()
    before = db.read_bytes()
    assert main(["runs", "list", "--db", str(db)]) == 0
    assert "arrived" in capsys.readouterr().out
    assert main(["runs", "export", "1", "--csv", str(tmp_path / "x.csv"), "--db", str(db)]) == 0
    assert db.read_bytes() == before


def test_the_list_can_be_cut_to_the_newest(tmp_path: Path, capsys) -> None:
    db = tmp_path / "runs.sqlite3"
    store = RunStore(db)
    ids = [store.start_run(f"ugv{k}", (1.0, 1.0), None) for k in range(5)]
    store.close()
    assert main(["runs", "list", "--limit", "2", "--db", str(db)]) == 0
    lines = capsys.readouterr().out.splitlines()
    assert [int(line.split()[0]) for line in lines] == ids[:2:-1][:2]
    assert main(["runs", "list", "--limit", "0", "--db", str(db)]) == 2
    assert "--limit" in capsys.readouterr().err


def test_an_id_sqlite_cannot_hold_is_one_line(tmp_path: Path, capsys) -> None:
    """``ispace runs export 9223372036854775808`` printed SQLite's OverflowError."""
    db = tmp_path / "runs.sqlite3"
    RunStore(db).close()
    for bad in (str(2**63), str(10**30), "0"):
        assert main(["runs", "export", bad, "--mcap", str(tmp_path / "x"), "--db", str(db)]) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and f"no run {bad}" in err and "9223372036854775807" in err
    assert not (tmp_path / "x").exists()


def test_an_output_that_cannot_be_written_is_said_at_once(tmp_path: Path, capsys) -> None:
    db = tmp_path / "runs.sqlite3"
    store = RunStore(db)
    run_id = stored_run(store)
    store.close()
    table = tmp_path / "run.csv"
    args = ["runs", "export", str(run_id), "--csv", str(table), "--mcap", "/no/dir/x.mcap"]
    assert main([*args, "--db", str(db)]) == 2
    err = capsys.readouterr().err
    assert err.count("\n") == 1 and "cannot write /no/dir/x.mcap" in err
    assert not table.exists()  # nothing was written: the MCAP's path was checked first
    if Path("/dev/full").exists():
        full = ["runs", "export", str(run_id), "--csv", "/dev/full", "--db", str(db)]
        assert main(full) == 2
        err = capsys.readouterr().err
        assert err.count("\n") == 1 and "cannot write /dev/full" in err


def test_an_export_is_written_as_it_is_read(
    tmp_path: Path, monkeypatch: pytest.MonkeyPatch
) -> None:
    """``ispace runs export`` of a 1M-step run peaked at 2.74 GB: it was built whole."""
    db = tmp_path / "runs.sqlite3"
    store = RunStore(db)
    run_id = long_run(store, 3000)
    store.close()
    mcap = tmp_path / "run.mcap"
    sizes: list[int] = []
    real = recording.mcap_body

    def watched(*args: Any) -> Iterator[bytes]:
        for piece in real(*args, batch=100, chunk_bytes=32 * 1024):  # small pieces
            sizes.append(mcap.stat().st_size)  # what is in the file when the next comes
            yield piece

    monkeypatch.setattr(recording, "mcap_body", watched)
    assert main(["runs", "export", str(run_id), "--mcap", str(mcap), "--db", str(db)]) == 0
    assert len(sizes) > 2 and 0 < sizes[-1] < mcap.stat().st_size
    assert len(read_mcap(mcap.read_bytes())["/ugv/ugv1/pose"]) == 3000


def test_a_run_to_stdout_and_as_json(tmp_path: Path, capsysbinary) -> None:
    """What the server's exports of a long run run in a child process (docs/api.md)."""
    db = tmp_path / "runs.sqlite3"
    store = RunStore(db)
    try:
        run_id = stored_run(store)
        whole = store.run(run_id)
    finally:
        store.close()
    assert main(["runs", "export", str(run_id), "--mcap", "-", "--nice", "5", "--db", str(db)]) == 0
    out, err = capsysbinary.readouterr()
    assert len(read_mcap(out)["/ugv/ugv1/pose"]) == 20 and b"as MCAP to -" in err
    assert main(["runs", "export", str(run_id), "--json", "-", "--db", str(db)]) == 0
    assert capsysbinary.readouterr().out == json.dumps(whole, separators=(",", ":")).encode()
    both = ["runs", "export", str(run_id), "--json", "-", "--csv", "-", "--db", str(db)]
    assert main(both) == 2
    assert b"only one of" in capsysbinary.readouterr().err
