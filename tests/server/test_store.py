import sqlite3

import pytest

from server.store import SAMPLE_COLUMNS, RunStore, StoreUnavailable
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
