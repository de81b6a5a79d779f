"""Reading the run store without writing it: :class:`RunReader`, a read-only connection
of its own, and the queries it shares with :class:`server.store.RunStore` (the store's
writer): the runs a page at a time, a run, its plan and map. Each SQLite error comes
out as :class:`StoreUnavailable`, naming what could not be done and where.
"""

from __future__ import annotations

import contextlib
import json
import sqlite3
from collections.abc import Iterator
from pathlib import Path
from types import TracebackType
from typing import Any

from server.errors import StoreUnavailable

# How long a write waits for another process's lock on the file before it gives up (the
# samples stay buffered; a run's start or end fails with StoreUnavailable).
BUSY_TIMEOUT_S = 0.5

SAMPLE_COLUMNS = (
    "run_id", "t", "seq", "est_x", "est_y", "est_theta", "linear_x", "angular_z",
    "loop_delay_s", "rtt_s", "gain", "true_x", "true_y", "true_theta", "state",
    "processing_s", "camera_latency_s", "ref_x", "ref_y",
)  # fmt: skip

# Columns added after the first release: a store written by an older server gains them
# (a reader, which never writes, reads them as NULL).
ADDED_COLUMNS = {
    "processing_s": "REAL", "camera_latency_s": "REAL", "ref_x": "REAL", "ref_y": "REAL"
}  # fmt: skip

# SQLite's INTEGER is 64-bit signed: an id outside it names no run (and SQLite would
# refuse to bind it).
MAX_RUN_ID = 2**63 - 1

# Rows read per batch by a reader: the memory of a read is a batch's, whatever the run.
READ_BATCH = 2000


class RunReader:
    """The store's file, read-only (``mode=ro``), on a connection of its own: for the
    listing and the exports, which must neither make nor change a file, nor wait for
    the writer's lock (SQLite's WAL lets a reader read while the server writes).

    A missing file, or one that is not a run store (empty, not SQLite, no runs table),
    is refused with :class:`StoreUnavailable`. One thread at a time may use it (the
    exports hand it from one worker thread to the next).
    """

    def __init__(self, path: Path) -> None:
        self.path = path
        if not path.is_file():
            raise StoreUnavailable(f"no run store at {path}: there is no such file")
        uri = f"{path.resolve().as_uri()}?mode=ro"
        try:
            self._db = sqlite3.connect(
                uri, uri=True, check_same_thread=False, isolation_level=None,
                timeout=BUSY_TIMEOUT_S,
            )  # fmt: skip
        except sqlite3.Error as err:
            raise StoreUnavailable(f"cannot open the run store {path}: {err}") from None
        try:
            tables = {r for (r,) in self._db.execute("SELECT name FROM sqlite_master")}
            columns = {row[1] for row in self._db.execute("PRAGMA table_info(samples)")}
        except sqlite3.DatabaseError as err:
            self._db.close()
            raise StoreUnavailable(
                f"{path} is not a run store ({err}): pass --db with the server's store"
            ) from None
        if not {"runs", "samples"} <= tables:
            self._db.close()
            raise StoreUnavailable(
                f"{path} is not a run store (it has no runs table): pass --db with the "
                "server's store"
            )
        self._has = {t for t in ("run_data", "frames") if t in tables}
        # A store from an older server lacks the columns added since: read as NULL.
        self._select = ", ".join(c if c in columns else f"NULL AS {c}" for c in SAMPLE_COLUMNS)

    def __enter__(self) -> RunReader:
        return self

    def __exit__(
        self, kind: type[BaseException] | None, err: BaseException | None, tb: TracebackType | None
    ) -> None:
        self.close()

    def close(self) -> None:
        self._db.close()

    def _failing(self, what: str) -> contextlib.AbstractContextManager[None]:
        return failing(self.path, what)

    @contextlib.contextmanager
    def snapshot(self) -> Iterator[None]:
        """One read transaction: every read inside sees the file as it was when the
        first one began (an export's samples and frames agree), whatever is written."""
        with self._failing("begin reading"):
            self._db.execute("BEGIN")
        try:
            yield
        finally:
            with contextlib.suppress(sqlite3.Error):
                self._db.execute("COMMIT")

    def runs(
        self, limit: int | None = None, before: int | None = None, ugv_id: str | None = None
    ) -> list[dict[str, Any]]:
        """As :meth:`RunStore.runs`."""
        with self._failing("list the runs"):
            return select_runs(self._db, limit, before, ugv_id)

    def run_row(self, run_id: int) -> dict[str, Any] | None:
        """The run's row, without its samples; None if there is no such run."""
        with self._failing("read a run"):
            return select_run(self._db, run_id)

    def span(self, run_id: int) -> tuple[float, float]:
        """From the earliest of the run's start and samples to the latest of its end
        and samples, whatever the clocks said: a frame is the run's if it falls within."""
        with self._failing("read a run's span"):
            row = self._db.execute(
                "SELECT r.started_at, r.ended_at, MIN(s.t), MAX(s.t) FROM runs r "
                "LEFT JOIN samples s ON s.run_id = r.run_id WHERE r.run_id = ?",
                (run_id,),
            ).fetchone()
        times = [float(t) for t in row if t is not None] if row else []
        if not times:
            raise StoreUnavailable(f"no run {run_id} in the run store {self.path}")
        return min(times), max(times)

    def sample_count(self, run_id: int) -> int:
        if not id_fits(run_id):
            return 0
        with self._failing("count samples"):
            (n,) = self._db.execute(
                "SELECT COUNT(*) FROM samples WHERE run_id = ?", (run_id,)
            ).fetchone()
        return int(n)

    def samples(self, run_id: int, batch: int = READ_BATCH) -> Iterator[dict[str, Any]]:
        """The run's samples in time order, read ``batch`` rows at a time."""
        if not id_fits(run_id):
            return
        with self._failing("read samples"):
            cur = self._db.execute(
                f"SELECT {self._select} FROM samples WHERE run_id = ? ORDER BY t", (run_id,)
            )
        while True:
            with self._failing("read samples"):
                rows = cur.fetchmany(batch)
            if not rows:
                return
            for r in rows:
                yield dict(zip(SAMPLE_COLUMNS, r, strict=True))

    def run_data(self, run_id: int) -> dict[str, tuple[float, bytes]]:
        if "run_data" not in self._has:
            return {}
        with self._failing("read a run's plan and map"):
            return select_run_data(self._db, run_id)

    def frames(self, t0: float, t1: float, batch: int = 64) -> Iterator[tuple[float, bytes]]:
        """The frames recorded from ``t0`` to ``t1``, in time order, a batch at a time
        (a frame is ~20 kB)."""
        if "frames" not in self._has:
            return
        with self._failing("read the recorded frames"):
            cur = self._db.execute(
                "SELECT t, jpeg FROM frames WHERE t >= ? AND t <= ? ORDER BY t", (t0, t1)
            )
        while True:
            with self._failing("read the recorded frames"):
                rows = cur.fetchmany(batch)
            if not rows:
                return
            for t, jpeg in rows:
                yield float(t), bytes(jpeg)


# -- the queries both share -------------------------------------------------------


@contextlib.contextmanager
def failing(path: Path | str, what: str) -> Iterator[None]:
    """A SQLite error inside, as StoreUnavailable: what could not be done, and where."""
    try:
        yield
    except sqlite3.Error as err:
        raise StoreUnavailable(f"cannot {what} in the run store {path}: {err}") from None


def id_fits(run_id: int) -> bool:
    return -MAX_RUN_ID - 1 <= run_id <= MAX_RUN_ID


def select_runs(
    db: sqlite3.Connection, limit: int | None, before: int | None, ugv_id: str | None
) -> list[dict[str, Any]]:
    where: list[str] = []
    params: list[Any] = []
    if before is not None and before <= MAX_RUN_ID:  # above it, every id is before
        if not id_fits(before):
            return []
        where.append("r.run_id < ?")
        params.append(before)
    if ugv_id is not None:
        where.append("r.ugv_id = ?")
        params.append(ugv_id)
    cur = db.execute(
        "SELECT r.*, (SELECT COUNT(*) FROM samples s WHERE s.run_id = r.run_id) AS samples "
        f"FROM runs r {'WHERE ' + ' AND '.join(where) if where else ''} "
        f"ORDER BY r.run_id DESC {'LIMIT ?' if limit is not None else ''}",
        (*params, *(() if limit is None else (limit,))),
    )
    names = [d[0] for d in cur.description]
    return [_decode(dict(zip(names, r, strict=True))) for r in cur.fetchall()]


def select_run(db: sqlite3.Connection, run_id: int) -> dict[str, Any] | None:
    if not id_fits(run_id):
        return None
    cur = db.execute("SELECT * FROM runs WHERE run_id = ?", (run_id,))
    row = cur.fetchone()
    if row is None:
        return None
    return _decode(dict(zip([d[0] for d in cur.description], row, strict=True)))


def select_run_data(db: sqlite3.Connection, run_id: int) -> dict[str, tuple[float, bytes]]:
    if not id_fits(run_id):
        return {}
    cur = db.execute("SELECT kind, t, data FROM run_data WHERE run_id = ? ORDER BY t", (run_id,))
    return {kind: (t, bytes(data)) for kind, t, data in cur.fetchall()}


def _decode(row: dict[str, Any]) -> dict[str, Any]:
    if row.get("metrics"):
        row["metrics"] = json.loads(row["metrics"])
    return row
