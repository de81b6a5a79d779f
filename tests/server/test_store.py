import sqlite3
import time

import pytest

import server.store
from server.run_reader import SAMPLE_COLUMNS, RunReader
from server.store import PLAN, Retention, RunStore, StoreUnavailable
from tests.server.records import record


def test_samples_round_trip_with_every_column(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3", flush_interval_s=0.05)
    try:
        run = store.start_run("ugv1", (3.7, 2.0), (0.3, 0.3, 0.0))
        values = {c: float(i) for i, c in enumerate(SAMPLE_COLUMNS)}
        values.update(run_id=run, state="navigating", seq=4)
        sample = record(**values)
        store.add_sample(sample)
        store.end_run(run, "arrived", {"final": {"distance_to_goal_m": 0.01}})
        stored = store.samples(run)
        assert len(stored) == 1
        assert stored[0]["camera_latency_s"] == sample.camera_latency_s
        assert stored[0]["state"] == "navigating"
    finally:
        store.close()


def test_a_store_from_an_older_server_gains_the_new_columns(tmp_path):
    path = tmp_path / "old.sqlite3"
    db = sqlite3.connect(path)
    db.executescript(
        "CREATE TABLE runs (run_id INTEGER PRIMARY KEY AUTOINCREMENT, ugv_id TEXT NOT NULL,"
        " goal_x REAL, goal_y REAL, start_x REAL, start_y REAL, start_theta REAL,"
        " started_at REAL NOT NULL, ended_at REAL, end_state TEXT, metrics TEXT);"
        "CREATE TABLE samples (run_id INTEGER NOT NULL, t REAL NOT NULL, seq INTEGER,"
        " est_x REAL, est_y REAL, est_theta REAL, linear_x REAL, angular_z REAL,"
        " loop_delay_s REAL, rtt_s REAL, gain REAL, true_x REAL, true_y REAL,"
        " true_theta REAL, state TEXT);"
        "INSERT INTO runs (ugv_id, started_at) VALUES ('old', 1.0);"
        "INSERT INTO samples (run_id, t, state) VALUES (1, 1.5, 'navigating');"
    )
    db.commit()
    db.close()
    store = RunStore(path)
    try:
        old = store.samples(1)
        assert old[0]["t"] == 1.5 and old[0]["camera_latency_s"] is None
        store.add_sample(record(1, 2.0, camera_latency_s=0.05))
        store.flush()
        assert store.samples(1)[-1]["camera_latency_s"] == 0.05
    finally:
        store.close()


def test_a_locked_file_keeps_the_samples_until_it_is_free(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3", flush_interval_s=3600)
    try:
        run = store.start_run("ugv1", (1.0, 1.0), None)
        other = sqlite3.connect(tmp_path / "runs.sqlite3", isolation_level=None)
        other.execute("BEGIN IMMEDIATE")  # another process holds the write lock
        for i in range(5):
            store.add_sample(record(run, float(i), seq=i))
        with pytest.raises(StoreUnavailable, match=r"runs\.sqlite3"):
            store.flush()
        with pytest.raises(StoreUnavailable, match="run store"):
            store.end_run(run, "arrived", {})
        other.execute("ROLLBACK")
        other.close()
        store.end_run(run, "arrived", {})
        assert [s["seq"] for s in store.samples(run)] == [0, 1, 2, 3, 4]
        assert store.run(run)["end_state"] == "arrived"
    finally:
        store.close()


def test_a_file_that_is_not_a_store_is_refused_with_its_path(tmp_path):
    bad = tmp_path / "runs.sqlite3"
    bad.write_bytes(b"this is not a database" * 100)
    with pytest.raises(StoreUnavailable, match=r"runs\.sqlite3.*--db"):
        RunStore(bad)


# -- reading without writing (the CLI, the exports) ---------------------------------


def test_a_reader_never_writes_what_it_is_given(tmp_path):
    """``ispace runs list --db EMPTYFILE`` turned an empty file into a store."""
    empty, junk, other = tmp_path / "empty", tmp_path / "junk", tmp_path / "other.sqlite3"
    empty.write_bytes(b"")
    junk.write_bytes(b"this is not a database" * 100)
    db = sqlite3.connect(other)
    db.execute("CREATE TABLE notes (x)")
    db.commit()
    db.close()
    for path in (empty, junk, other):
        before = path.read_bytes()
        with pytest.raises(StoreUnavailable, match=rf"{path.name} is not a run store"):
            RunReader(path)
        assert path.read_bytes() == before
    missing = tmp_path / "missing.sqlite3"
    with pytest.raises(StoreUnavailable, match=r"no run store at .*missing\.sqlite3"):
        RunReader(missing)
    assert not missing.exists()


def test_a_reader_sees_what_a_running_store_wrote(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3", flush_interval_s=3600)
    try:
        run = store.start_run("ugv1", (1.0, 2.0), None)
        for i in range(7):
            store.add_sample(record(run, float(i), seq=i))
        store.end_run(run, "arrived", {"final": None})
        with RunReader(tmp_path / "runs.sqlite3") as reader:
            (row,) = reader.runs()
            assert row["run_id"] == run and row["samples"] == 7
            assert row["end_state"] == "arrived" and row["metrics"] == {"final": None}
            assert list(reader.samples(run, batch=3)) == store.samples(run)
            assert reader.run_row(run) == {k: v for k, v in row.items() if k != "samples"}
            # from the earliest of its start and samples to the latest of its end and samples
            assert reader.span(run) == (0.0, row["ended_at"])
    finally:
        store.close()


def test_a_reader_reads_a_store_from_an_older_server_as_it_is(tmp_path):
    path = tmp_path / "old.sqlite3"
    db = sqlite3.connect(path)
    db.executescript(
        "CREATE TABLE runs (run_id INTEGER PRIMARY KEY AUTOINCREMENT, ugv_id TEXT NOT NULL,"
        " goal_x REAL, goal_y REAL, start_x REAL, start_y REAL, start_theta REAL,"
        " started_at REAL NOT NULL, ended_at REAL, end_state TEXT, metrics TEXT);"
        "CREATE TABLE samples (run_id INTEGER NOT NULL, t REAL NOT NULL, seq INTEGER,"
        " est_x REAL, est_y REAL, est_theta REAL, linear_x REAL, angular_z REAL,"
        " loop_delay_s REAL, rtt_s REAL, gain REAL, true_x REAL, true_y REAL,"
        " true_theta REAL, state TEXT);"
        "INSERT INTO runs (ugv_id, started_at) VALUES ('old', 1.0);"
        "INSERT INTO samples (run_id, t, state) VALUES (1, 1.5, 'navigating');"
    )
    db.commit()
    db.close()
    before = path.read_bytes()
    with RunReader(path) as reader:
        (sample,) = reader.samples(1)
        assert tuple(sample) == SAMPLE_COLUMNS and sample["camera_latency_s"] is None
        assert reader.run_data(1) == {} and list(reader.frames(0, 10)) == []
    assert path.read_bytes() == before  # no column added


def test_a_run_id_sqlite_cannot_hold_is_no_run(tmp_path):
    """``ispace runs export 9223372036854775808`` failed with SQLite's OverflowError."""
    store = RunStore(tmp_path / "runs.sqlite3")
    try:
        for bad in (2**63, -(2**63) - 1, 10**40):
            assert store.run(bad) is None
            with RunReader(store.path) as reader:
                assert reader.run_row(bad) is None
    finally:
        store.close()


# -- pages --------------------------------------------------------------------------


def test_runs_are_listed_a_page_at_a_time(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3")
    try:
        ids = [store.start_run("ugv1" if i % 2 else "ugv2", (1.0, 1.0), None) for i in range(7)]
        newest = ids[::-1]
        assert [r["run_id"] for r in store.runs()] == newest
        assert [r["run_id"] for r in store.runs(limit=3)] == newest[:3]
        assert [r["run_id"] for r in store.runs(limit=3, before=newest[2])] == newest[3:6]
        assert [r["run_id"] for r in store.runs(before=newest[5])] == newest[6:]
        assert [r["run_id"] for r in store.runs(ugv_id="ugv1")] == [i for i in newest if i % 2 == 0]
        with RunReader(store.path) as reader:
            assert reader.runs(limit=3, before=newest[2]) == store.runs(limit=3, before=newest[2])
    finally:
        store.close()


# -- retention ----------------------------------------------------------------------


def ended_runs(store, n, ended_at=None, samples=3):
    ids = []
    for _ in range(n):
        run = store.start_run("ugv1", (1.0, 1.0), None)
        started = store.run(run)["started_at"]
        for k in range(samples):
            store.add_sample(record(run, started + k, seq=k))
        store.add_run_data(run, PLAN, started, b"path")
        store.end_run(run, "arrived", {}, ended_at=ended_at)
        ids.append(run)
    return ids


def test_the_retention_keeps_the_newest_runs(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3", retention=Retention(keep_runs=3))
    try:
        ids = ended_runs(store, 5)
        going_on = store.start_run("ugv1", (1.0, 1.0), None)
        oldest_kept = store.run(ids[3])["started_at"]
        store.add_frame(oldest_kept - 10, b"a frame of run 1, 2 or 3")
        store.add_frame(oldest_kept, b"a frame of run 4")
        assert sorted(store.sweep()) == ids[:3]  # 3 newest: two ended, one going on
        assert [r["run_id"] for r in store.runs()] == [going_on, ids[4], ids[3]]
        for gone in ids[:3]:
            assert store.run(gone) is None and store.run_data(gone) == {}
            assert store.samples(gone) == []
        kept = store.run(ids[3])
        assert len(kept["samples"]) == 3 and store.run_data(ids[3])
        # the frames of the runs gone, and only those
        assert store.frames(0, 2**40) == [(oldest_kept, b"a frame of run 4")]
        assert store.sweep() == []
    finally:
        store.close()


def test_a_run_going_on_is_never_swept(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3", retention=Retention(keep_runs=1, keep_days=1))
    try:
        old = store.start_run("ugv1", (1.0, 1.0), None)
        newer = store.start_run("ugv2", (1.0, 1.0), None)
        assert store.sweep() == []
        assert {r["run_id"] for r in store.runs()} == {old, newer}
    finally:
        store.close()


def test_the_retention_drops_runs_older_than_its_age(tmp_path):
    store = RunStore(tmp_path / "runs.sqlite3", retention=Retention(keep_days=2))
    try:
        now = time.time()
        old = ended_runs(store, 2, ended_at=now - 3 * 86400)
        recent = ended_runs(store, 2, ended_at=now - 1 * 86400)
        assert sorted(store.sweep()) == old
        assert sorted(r["run_id"] for r in store.runs()) == recent
    finally:
        store.close()


def test_the_retention_is_applied_when_a_run_starts(tmp_path):
    store = RunStore(
        tmp_path / "runs.sqlite3", flush_interval_s=0.01, retention=Retention(keep_runs=2)
    )
    try:
        ids = ended_runs(store, 4)
        deadline = time.monotonic() + 10
        while len(store.runs()) > 2 and time.monotonic() < deadline:
            time.sleep(0.01)  # the flusher sweeps once the run has started
        assert [r["run_id"] for r in store.runs()] == ids[:1:-1]
    finally:
        store.close()


def test_a_store_over_its_limit_is_swept_when_opened(tmp_path):
    path = tmp_path / "runs.sqlite3"
    store = RunStore(path)
    ids = ended_runs(store, 4, samples=50)
    store.close()
    store = RunStore(path, flush_interval_s=0.01, retention=Retention(keep_runs=1))
    try:
        deadline = time.monotonic() + 10
        while len(store.runs()) > 1 and time.monotonic() < deadline:
            time.sleep(0.01)  # no run started: the flusher sweeps once at opening
        assert [r["run_id"] for r in store.runs()] == ids[-1:]
    finally:
        store.close()


def test_a_large_sweep_is_done_a_share_at_a_time(tmp_path, monkeypatch):
    monkeypatch.setattr(server.store, "DELETE_BATCH", 25)  # rows per transaction
    store = RunStore(tmp_path / "runs.sqlite3", flush_interval_s=3600, retention=Retention(1))
    try:
        big, small = ended_runs(store, 1, samples=120), ended_runs(store, 1)
        assert store.sweep(max_rows=50) == []  # 50 of the big run's 120 samples
        assert len(store.samples(big[0])) == 70
        assert store.sweep(max_rows=50) == []
        assert store.sweep(max_rows=50) == big
        assert [r["run_id"] for r in store.runs()] == small
    finally:
        store.close()
