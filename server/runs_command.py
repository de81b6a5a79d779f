"""``ispace runs``: the stored runs from the command line, without a server.

``ispace runs list`` lists them; ``ispace runs export ID --mcap FILE`` writes a run as an
MCAP recording (Foxglove's schemas, as ``GET /api/runs/ID?format=mcap``), ``--csv FILE``
its samples as CSV (as ``?format=csv``). The store is read where the server keeps it
(``--db``, else ISPACE_SERVER_DB_PATH, else the server's default); a running server may
go on writing it meanwhile (SQLite's WAL).

Both only read: the store is opened read-only (never made, never changed: a file that
is not a store is refused), and a run is written to its file as it is read, a batch
of rows at a time, so that a run of a million steps takes no more memory than one of
a hundred.
"""

from __future__ import annotations

import argparse
import contextlib
import os
import sys
from collections.abc import Iterator
from pathlib import Path
from typing import TYPE_CHECKING, Any, BinaryIO

from server.settings import ServerSettings
from shared.errors import InvalidParameter

if TYPE_CHECKING:
    from server.run_reader import RunReader

MAX_RUN_ID = 2**63 - 1  # SQLite's INTEGER (server.store, not imported for --help)
STDOUT = "-"

HELP = "list the stored runs, or export one as MCAP (Foxglove) or CSV"


def register(sub: Any) -> None:
    default_db = ServerSettings.model_fields["db_path"].default
    p = sub.add_parser(
        "runs",
        help=HELP,
        description=(
            "The runs the server stored (SQLite). 'export ID --mcap FILE' writes run ID as "
            "an MCAP recording to open in Foxglove (docs/foxglove.md); '--csv FILE' writes "
            "its samples as CSV."
        ),
    )
    # --db after the action, where one writes it: ispace runs export 3 --mcap f --db x
    common = argparse.ArgumentParser(add_help=False)
    common.add_argument(
        "--db",
        type=Path,
        default=None,
        metavar="PATH",
        help=f"the SQLite run store (default ./{default_db}; ISPACE_SERVER_DB_PATH)",
    )
    actions = p.add_subparsers(
        dest="action", metavar="ACTION", required=True, help="list, or export"
    )
    listing = actions.add_parser("list", parents=[common], help="one line per run, newest first")
    listing.add_argument("--limit", type=int, metavar="N", help="only the newest N runs")
    export = actions.add_parser(
        "export", parents=[common], help="write a run as MCAP, CSV and/or JSON ('-': stdout)"
    )
    export.add_argument("run_id", type=int, metavar="ID", help="the run's id")
    export.add_argument("--mcap", type=Path, metavar="FILE", help="write the run as MCAP")
    export.add_argument("--csv", type=Path, metavar="FILE", help="write its samples as CSV")
    export.add_argument(
        "--json", type=Path, metavar="FILE", help="write its row and samples as JSON (as the API)"
    )
    export.add_argument(
        "--nice",
        type=int,
        default=0,
        metavar="N",
        help="run N steps lower in priority (the server's exports use 10, below its frames)",
    )
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from server.settings import load_settings
    from shared.startup import given, invalid_settings

    try:
        settings = load_settings(**given(args, db_path="db"))
    except ValidationError as err:
        raise invalid_settings(err) from None
    db = settings.db_path
    if not db.is_file():
        raise InvalidParameter(f"no run store at {db} (pass --db PATH)")
    if args.action == "list" and args.limit is not None and args.limit < 1:
        raise InvalidParameter(f"--limit must be at least 1, not {args.limit}")
    if args.action == "export":
        outputs = {
            k: v for k, v in (("csv", args.csv), ("json", args.json), ("mcap", args.mcap)) if v
        }
        if not outputs:
            raise InvalidParameter("say what to write: --mcap FILE, --csv FILE and/or --json FILE")
        if sum(str(path) == STDOUT for path in outputs.values()) > 1:
            raise InvalidParameter("only one of --mcap, --csv and --json can be '-' (stdout)")
        if not 1 <= args.run_id <= MAX_RUN_ID:
            raise InvalidParameter(
                f"no run {args.run_id} in {db}: run ids are 1 to {MAX_RUN_ID} "
                "(ispace runs list shows them)"
            )
        if args.nice:
            try:
                os.nice(args.nice)
            except OSError as err:  # a higher priority needs privileges
                raise InvalidParameter(f"--nice {args.nice}: {err.strerror}") from None
    from server.run_reader import RunReader

    with RunReader(db) as reader:
        if args.action == "list":
            for listed in reader.runs(limit=args.limit):
                print(
                    f"{listed['run_id']:>5}  {listed['ugv_id']:<10} "
                    f"{listed['end_state'] or 'running':<14} {listed['samples']:>6} samples"
                )
            return 0
        row = reader.run_row(args.run_id)
        if row is None:
            raise InvalidParameter(f"no run {args.run_id} in {db} (ispace runs list shows them)")
        with contextlib.ExitStack() as stack:
            # Every file opened before any work: a path that cannot be written is said
            # at once, not after another file is done.
            files = {name: stack.enter_context(_Output(path)) for name, path in outputs.items()}
            for name, out in files.items():
                with reader.snapshot():
                    out.write_all(_chunks(name, reader, row))
                    steps = reader.sample_count(args.run_id)
                what = {"csv": "samples", "json": "row and samples", "mcap": "recording"}[name]
                # What it wrote is said on stderr when the data goes to stdout.
                print(
                    f"wrote run {args.run_id}'s {what} ({steps} control steps) as "
                    f"{name.upper()} to {out.path}",
                    file=sys.stderr if out.to_stdout else sys.stdout,
                )
        return 0


def _chunks(name: str, reader: RunReader, row: dict[str, Any]) -> Iterator[bytes]:
    """The run as ``name`` (csv, json, mcap), a piece at a time, in the reader's snapshot."""
    from server.run_formats import csv_chunks, json_chunks

    run_id = int(row["run_id"])
    if name == "csv":
        return csv_chunks(reader.samples(run_id))
    if name == "json":
        return json_chunks(row, reader.samples(run_id))
    from server.viz.recording import mcap_body

    return mcap_body(reader, row)


class _Output:
    """A file written as the chunks come. One that cannot be written is said in one
    line; a regular file left unfinished (a failure, Ctrl-C) is removed, a device is
    left alone."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self.to_stdout = str(path) == STDOUT
        self._regular = not self.to_stdout and (not path.exists() or path.is_file())
        self._file: BinaryIO | None = None
        self._done = False

    def __enter__(self) -> _Output:
        if self.to_stdout:
            self._file = sys.stdout.buffer
            return self
        try:
            self._file = self.path.open("wb")
        except OSError as err:
            raise self._refusal(err) from None
        return self

    def write_all(self, chunks: Iterator[bytes]) -> None:
        assert self._file is not None
        try:
            for chunk in chunks:
                self._file.write(chunk)
            self._file.flush()
        except OSError as err:
            raise self._refusal(err) from None
        self._done = True

    def __exit__(self, kind: type[BaseException] | None, *rest: object) -> None:
        assert self._file is not None
        if self.to_stdout:
            return  # not ours to close
        try:
            self._file.close()
        except OSError as err:
            self._done = False
            if kind is None:
                raise self._refusal(err) from None
        finally:
            if not self._done and self._regular and self.path.is_file():
                with contextlib.suppress(OSError):
                    self.path.unlink()

    def _refusal(self, err: OSError) -> InvalidParameter:
        return InvalidParameter(f"cannot write {self.path}: {err.strerror or err}")
