"""The run store: SQLite in WAL mode, one row per run and one per control step, with
what a run's recording needs besides (its map and ideal path; the camera's frames while
a run goes on, if frame recording is on).

Samples are buffered and committed by a background thread at least every
``flush_interval_s`` (0.25 s by default), so after a ``kill -9`` every sample older than
a second is in the file. All access goes through one connection guarded by a lock;
buffering a sample takes another, so that it never waits for the file. When the file is
locked by someone else or cannot be written, a flush rolls back and keeps its samples
for the next one, and the error says which file and why.

What only reads (``ispace runs``, and the server's exports, which may read a million
rows) goes through a :class:`RunReader`: a connection of its own, opened read-only, so
that it never makes or changes a file and never holds the writer's lock; its rows come
in batches, never all at once.

The retention rule (:class:`Retention`): a run is deleted, with its samples, run data
and the frames no kept run spans, once it has ended and either ``keep_runs`` newer runs
are stored or it ended more than ``keep_days`` ago (0: no such limit). A run going on
is never deleted. The flusher thread sweeps when the store opens and after each run
starts, in small transactions, so that the lock is never held for long.
"""

from __future__ import annotations

import contextlib
import io
import json
import logging
import sqlite3
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np
import numpy.typing as npt

from server.actions import SampleRecord
from server.errors import StoreUnavailable
from server.run_reader import (
    ADDED_COLUMNS,
    BUSY_TIMEOUT_S,
    SAMPLE_COLUMNS,
    RunReader,
    failing,
    id_fits,
    select_run,
    select_run_data,
    select_runs,
)

log = logging.getLogger("ispace.store")


SCHEMA = """
CREATE TABLE IF NOT EXISTS runs (
    run_id INTEGER PRIMARY KEY AUTOINCREMENT,
    ugv_id TEXT NOT NULL,
    goal_x REAL, goal_y REAL,
    start_x REAL, start_y REAL, start_theta REAL,
    started_at REAL NOT NULL,
    ended_at REAL,
    end_state TEXT,
    metrics TEXT
);
CREATE TABLE IF NOT EXISTS samples (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    t REAL NOT NULL,
    seq INTEGER,
    est_x REAL, est_y REAL, est_theta REAL,
    linear_x REAL, angular_z REAL,
    loop_delay_s REAL, rtt_s REAL, gain REAL,
    true_x REAL, true_y REAL, true_theta REAL,
    state TEXT,
    processing_s REAL,
    camera_latency_s REAL
);
CREATE INDEX IF NOT EXISTS samples_run ON samples(run_id, t);
CREATE TABLE IF NOT EXISTS run_data (
    run_id INTEGER NOT NULL REFERENCES runs(run_id),
    kind TEXT NOT NULL,
    t REAL NOT NULL,
    data BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS run_data_run ON run_data(run_id, kind);
CREATE TABLE IF NOT EXISTS frames (
    t REAL NOT NULL,
    jpeg BLOB NOT NULL
);
CREATE INDEX IF NOT EXISTS frames_t ON frames(t);
"""
# What run_data holds: the ideal path the run is scored on ((N, 2) float64 meters,
# little-endian) and the obstacle map it started on (see pack_map).
PLAN, MAP = "plan", "map"

# Rows deleted per transaction by the retention sweep: the lock is held that long only.
DELETE_BATCH = 5000
# ... and per pass of the flusher, which commits the samples between passes.
SWEEP_ROWS_PER_PASS = 4 * DELETE_BATCH
DAY_S = 86400.0


@dataclass(frozen=True)
class Retention:
    """Which ended runs the store keeps (0: no limit of that kind; see the module)."""

    keep_runs: int = 0
    keep_days: float = 0.0

    @property
    def limited(self) -> bool:
        return self.keep_runs > 0 or self.keep_days > 0


def pack_map(
    obstacles: npt.NDArray[np.bool_], free: npt.NDArray[np.bool_], resolution_m: float
) -> bytes:
    """An obstacle map as run_data keeps it (compressed: a few kB at 320 x 240)."""
    out = io.BytesIO()
    np.savez_compressed(out, obstacles=obstacles, free=free, resolution_m=resolution_m)
    return out.getvalue()


def unpack_map(
    data: bytes,
) -> tuple[npt.NDArray[np.bool_], npt.NDArray[np.bool_], float]:
    """(obstacles, free, resolution_m) of :func:`pack_map`'s bytes."""
    with np.load(io.BytesIO(data)) as found:
        return found["obstacles"], found["free"], float(found["resolution_m"])


def pack_path(path: npt.NDArray[np.float64]) -> bytes:
    return np.ascontiguousarray(path, dtype="<f8").reshape(-1, 2).tobytes()


def unpack_path(data: bytes) -> npt.NDArray[np.float64]:
    return np.frombuffer(data, dtype="<f8").reshape(-1, 2).astype(np.float64)


class RunStore:
    def __init__(
        self, path: Path, flush_interval_s: float = 0.25, retention: Retention | None = None
    ) -> None:
        self.path = path
        self.retention = retention or Retention()
        try:
            self._db = sqlite3.connect(
                str(path), check_same_thread=False, isolation_level=None, timeout=BUSY_TIMEOUT_S
            )
            self._db.execute("PRAGMA journal_mode=WAL")
            self._db.execute("PRAGMA synchronous=NORMAL")
            self._db.executescript(SCHEMA)
            have = {row[1] for row in self._db.execute("PRAGMA table_info(samples)")}
            for name, kind in ADDED_COLUMNS.items():
                if name not in have:
                    self._db.execute(f"ALTER TABLE samples ADD COLUMN {name} {kind}")
        except sqlite3.Error as err:
            raise StoreUnavailable(
                f"cannot use {path} as the run store ({err}): move it away, free it, or "
                "pass --db (ISPACE_SERVER_DB_PATH) with another file"
            ) from None
        self._lock = threading.Lock()  # the connection
        self._pending_lock = threading.Lock()  # the buffer
        self._pending: list[tuple[Any, ...]] = []
        self._pending_frames: list[tuple[float, bytes]] = []
        self._stop = threading.Event()
        self._interval = flush_interval_s
        self._sweep_due = threading.Event()  # set by a run's start (and the opening)
        if self.retention.limited:
            self._sweep_due.set()
        self._thread = threading.Thread(target=self._flusher, name="run-store", daemon=True)
        self._thread.start()

    # -- runs ---------------------------------------------------------------------
    def start_run(
        self, ugv_id: str, goal: tuple[float, float], start: tuple[float, float, float] | None
    ) -> int:
        sx, sy, st = start if start is not None else (None, None, None)
        with self._lock, self._failing("start a run"):
            cur = self._db.execute(
                "INSERT INTO runs (ugv_id, goal_x, goal_y, start_x, start_y, start_theta, "
                "started_at) VALUES (?, ?, ?, ?, ?, ?, ?)",
                (ugv_id, goal[0], goal[1], sx, sy, st, time.time()),
            )
            run_id = int(cur.lastrowid or 0)
        if self.retention.limited:
            self._sweep_due.set()  # for the flusher: off the caller's thread
        return run_id

    def end_run(
        self, run_id: int, state: str, metrics: dict[str, Any], ended_at: float | None = None
    ) -> None:
        self.flush()
        with self._lock, self._failing("end a run"):
            self._db.execute(
                "UPDATE runs SET ended_at = ?, end_state = ?, metrics = ? WHERE run_id = ?",
                (time.time() if ended_at is None else ended_at, state, json.dumps(metrics), run_id),
            )

    def open_runs(self) -> list[dict[str, Any]]:
        """Runs with no end state: at start-up, runs that a crash interrupted."""
        with self._lock, self._failing("list the open runs"):
            cur = self._db.execute(
                "SELECT r.run_id, r.started_at, (SELECT MAX(t) FROM samples s "
                "WHERE s.run_id = r.run_id) AS last_sample_t FROM runs r "
                "WHERE r.end_state IS NULL ORDER BY r.run_id"
            )
            return [
                dict(zip(("run_id", "started_at", "last_sample_t"), row, strict=True))
                for row in cur.fetchall()
            ]

    def add_sample(self, sample: SampleRecord) -> None:
        row = tuple(getattr(sample, c) for c in SAMPLE_COLUMNS)
        with self._pending_lock:
            self._pending.append(row)

    def add_run_data(self, run_id: int, kind: str, t: float, data: bytes) -> None:
        """Keep what a run's recording needs besides its samples (PLAN, MAP), once,
        when the run starts."""
        with self._lock, self._failing("store a run's plan and map"):
            self._db.execute(
                "INSERT INTO run_data (run_id, kind, t, data) VALUES (?, ?, ?, ?)",
                (run_id, kind, t, data),
            )

    def add_frame(self, t: float, jpeg: bytes) -> None:
        """A camera frame (captured at ``t``) for the recordings of the runs going on:
        buffered, as samples are, so that the frame loop never waits for the file."""
        with self._pending_lock:
            self._pending_frames.append((t, jpeg))

    def _failing(self, what: str) -> contextlib.AbstractContextManager[None]:
        return failing(self.path, what)

    # -- reads --------------------------------------------------------------------
    def runs(
        self, limit: int | None = None, before: int | None = None, ugv_id: str | None = None
    ) -> list[dict[str, Any]]:
        """The runs, newest first, each with its sample count: at most ``limit``, of
        ids below ``before`` (the page after the one that ended there), of one UGV."""
        with self._lock, self._failing("list the runs"):
            return select_runs(self._db, limit, before, ugv_id)

    def run(self, run_id: int) -> dict[str, Any] | None:
        with self._lock, self._failing("read a run"):
            out = select_run(self._db, run_id)
        if out is None:
            return None
        out["samples"] = self.samples(run_id)
        return out

    def samples(self, run_id: int) -> list[dict[str, Any]]:
        with contextlib.suppress(StoreUnavailable):
            self.flush()  # what cannot be written yet is still read from the file
        if not id_fits(run_id):
            return []
        with self._lock, self._failing("read samples"):
            cur = self._db.execute(
                f"SELECT {', '.join(SAMPLE_COLUMNS)} FROM samples WHERE run_id = ? ORDER BY t",
                (run_id,),
            )
            return [dict(zip(SAMPLE_COLUMNS, r, strict=True)) for r in cur.fetchall()]

    def run_data(self, run_id: int) -> dict[str, tuple[float, bytes]]:
        """A run's PLAN and MAP (whichever it has), each with its time."""
        with self._lock, self._failing("read a run's plan and map"):
            return select_run_data(self._db, run_id)

    def frames(self, t0: float, t1: float) -> list[tuple[float, bytes]]:
        """The frames recorded from ``t0`` to ``t1`` (a run's span), in time order."""
        with contextlib.suppress(StoreUnavailable):
            self.flush()
        with self._lock, self._failing("read the recorded frames"):
            cur = self._db.execute(
                "SELECT t, jpeg FROM frames WHERE t >= ? AND t <= ? ORDER BY t", (t0, t1)
            )
            return [(t, bytes(jpeg)) for t, jpeg in cur.fetchall()]

    def reader(self) -> RunReader:
        """A reader of this store's file that sees every sample buffered until now."""
        with contextlib.suppress(StoreUnavailable):
            self.flush()  # what cannot be written yet is not in the export
        return RunReader(self.path)

    # -- retention ----------------------------------------------------------------
    def sweep(self, max_rows: int | None = None) -> list[int]:
        """Delete the runs the retention rule no longer keeps (see the module), at most
        DELETE_BATCH rows per transaction, and about ``max_rows`` in all (None: until
        done; the flusher sweeps a share at a time, between its commits, and goes on at
        its next pass). The ids of the runs deleted whole."""
        if not self.retention.limited:
            return []
        with contextlib.suppress(StoreUnavailable):
            self.flush()  # the frames buffered are swept too
        with self._lock, self._failing("find the runs past the retention"):
            expired = self._expired()
        budget = [max_rows if max_rows is not None else -1]
        deleted = []
        for run_id in expired:
            for table in ("samples", "run_data"):
                done = self._delete_batches(
                    f"DELETE FROM {table} WHERE rowid IN "
                    f"(SELECT rowid FROM {table} WHERE run_id = ? LIMIT {DELETE_BATCH})",
                    (run_id,),
                    budget,
                )
                if not done:
                    self._sweep_due.set()  # the rest at the next pass
                    break
            else:
                with self._lock, self._failing("delete a run past the retention"):
                    self._db.execute("DELETE FROM runs WHERE run_id = ?", (run_id,))
                deleted.append(run_id)
                continue
            break
        if deleted:
            # A frame is kept for the runs that span it; none spans one older than the
            # oldest run kept (frames are recorded only while a run goes on).
            with self._lock, self._failing("find the oldest run kept"):
                (oldest,) = self._db.execute("SELECT MIN(started_at) FROM runs").fetchone()
            if not self._delete_batches(
                "DELETE FROM frames WHERE rowid IN (SELECT rowid FROM frames "
                f"WHERE t < ? LIMIT {DELETE_BATCH})",
                (float("inf") if oldest is None else float(oldest),),
                budget,
            ):
                self._sweep_due.set()
            log.info("the retention rule deleted %d run(s): %s", len(deleted), deleted)
        return deleted

    def _expired(self) -> list[int]:
        keep = self.retention
        cutoff = time.time() - keep.keep_days * DAY_S if keep.keep_days > 0 else -1.0
        below = -1  # the runs older than the newest keep_runs
        if keep.keep_runs > 0:
            found = self._db.execute(
                "SELECT run_id FROM runs ORDER BY run_id DESC LIMIT 1 OFFSET ?",
                (keep.keep_runs - 1,),
            ).fetchone()
            below = -1 if found is None else int(found[0])
        cur = self._db.execute(
            "SELECT run_id FROM runs WHERE ended_at IS NOT NULL AND (run_id < ? OR ended_at < ?) "
            "ORDER BY run_id",
            (below, cutoff),
        )
        return [int(r) for (r,) in cur.fetchall()]

    def _delete_batches(self, sql: str, params: tuple[Any, ...], budget: list[int]) -> bool:
        """Run ``sql`` (a DELETE of at most DELETE_BATCH rows) until it deletes fewer;
        False if the budget (rows, -1: none) ran out first."""
        while budget[0] != 0:
            with self._lock, self._failing("delete rows past the retention"):
                n = self._db.execute(sql, params).rowcount
            if budget[0] > 0:
                budget[0] = max(0, budget[0] - n)
            if n < DELETE_BATCH:
                return True
        return False

    # -- durability ---------------------------------------------------------------
    def flush(self) -> None:
        """Commit the buffered samples; on failure they stay buffered (StoreUnavailable)."""
        with self._lock:
            with self._pending_lock:
                rows, self._pending = self._pending, []
                frames, self._pending_frames = self._pending_frames, []
            if not rows and not frames:
                return
            placeholders = ", ".join("?" * len(SAMPLE_COLUMNS))
            try:
                self._db.execute("BEGIN")
                self._db.executemany(
                    f"INSERT INTO samples ({', '.join(SAMPLE_COLUMNS)}) VALUES ({placeholders})",
                    rows,
                )
                self._db.executemany("INSERT INTO frames (t, jpeg) VALUES (?, ?)", frames)
                self._db.execute("COMMIT")
            except sqlite3.Error as err:
                with contextlib.suppress(sqlite3.Error):
                    self._db.execute("ROLLBACK")
                with self._pending_lock:
                    self._pending[:0] = rows  # kept, in order, for the next flush
                    self._pending_frames[:0] = frames
                raise StoreUnavailable(
                    f"cannot write {len(rows)} samples to the run store {self.path}: {err}"
                ) from None

    def _flusher(self) -> None:
        failing = False
        while not self._stop.wait(self._interval):
            if self._sweep_due.is_set():
                self._sweep_due.clear()
                try:
                    self.sweep(max_rows=SWEEP_ROWS_PER_PASS)
                except StoreUnavailable as err:
                    log.warning("%s (the retention sweep is retried)", err)
                    self._sweep_due.set()
            try:
                self.flush()
            except StoreUnavailable as err:
                if not failing:
                    log.warning("%s (kept in memory; retrying)", err)
                failing = True
            else:
                if failing:
                    log.warning("the run store %s is writable again", self.path)
                failing = False

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=2)
        try:
            self.flush()
        except StoreUnavailable as err:
            log.error("%s: these samples are lost", err)
        with self._lock:
            self._db.close()
