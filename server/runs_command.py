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
from collections.abc import Iterator
from pathlib import Path
from typing import Any, BinaryIO

from server.settings import ServerSettings
from shared.errors import InvalidParameter

MAX_RUN_ID = 2**63 - 1  # SQLite's INTEGER (server.store, not imported for --help)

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
    export = actions.add_parser("export", parents=[common], help="write a run as MCAP and/or CSV")
    export.add_argument("run_id", type=int, metavar="ID", help="the run's id")
    export.add_argument("--mcap", type=Path, metavar="FILE", help="write the run as MCAP")
    export.add_argument("--csv", type=Path, metavar="FILE", help="write its samples as CSV")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from server.settings import load_settings
    from server.store import RunReader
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
        if args.mcap is None and args.csv is None:
            raise InvalidParameter("say what to write: --mcap FILE and/or --csv FILE")
        if not 1 <= args.run_id <= MAX_RUN_ID:
            raise InvalidParameter(
                f"no run {args.run_id} in {db}: run ids are 1 to {MAX_RUN_ID} "
                "(ispace runs list shows them)"
            )
    with RunReader(db) as reader:
        if args.action == "list":
            for row in reader.runs(limit=args.limit):
                print(
                    f"{row['run_id']:>5}  {row['ugv_id']:<10} {row['end_state'] or 'running':<14}"
                    f" {row['samples']:>6} samples"
                )
            return 0
        if reader.run_row(args.run_id) is None:
            raise InvalidParameter(f"no run {args.run_id} in {db} (ispace runs list shows them)")
        with contextlib.ExitStack() as outputs:
            # Both files opened before any work: a path that cannot be written is said
            # at once, not after the other file is done.
            csv_out = None if args.csv is None else outputs.enter_context(_Output(args.csv))
            mcap_out = None if args.mcap is None else outputs.enter_context(_Output(args.mcap))
            if csv_out is not None:
                from server.run_formats import csv_chunks

                with reader.snapshot():
                    csv_out.write_all(csv_chunks(reader.samples(args.run_id)))
                    steps = reader.sample_count(args.run_id)
                print(f"wrote run {args.run_id}'s {steps} samples to {args.csv}")
            if mcap_out is not None:
                from server.viz.recording import mcap_chunks

                mcap_out.write_all(mcap_chunks(reader, args.run_id))
                steps = reader.sample_count(args.run_id)
                print(f"wrote run {args.run_id} ({steps} control steps) as MCAP to {args.mcap}")
        return 0


class _Output:
    """A file written as the chunks come. One that cannot be written is said in one
    line; a regular file left unfinished (a failure, Ctrl-C) is removed, a device is
    left alone."""

    def __init__(self, path: Path) -> None:
        self.path = path
        self._regular = not path.exists() or path.is_file()
        self._file: BinaryIO | None = None
        self._done = False

    def __enter__(self) -> _Output:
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
