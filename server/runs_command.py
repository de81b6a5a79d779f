"""``ispace runs``: the stored runs from the command line, without a server.

``ispace runs list`` lists them; ``ispace runs export ID --mcap FILE`` writes a run as an
MCAP recording (Foxglove's schemas, as ``GET /api/runs/ID?format=mcap``), ``--csv FILE``
its samples as CSV (as ``?format=csv``). The store is read where the server keeps it
(``--db``, else ISPACE_SERVER_DB_PATH, else the server's default); a running server may
go on writing it meanwhile (SQLite's WAL).
"""

from __future__ import annotations

import argparse
import csv
from pathlib import Path
from typing import Any

from server.settings import ServerSettings
from shared.errors import InvalidParameter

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
    actions.add_parser("list", parents=[common], help="one line per run, newest first")
    export = actions.add_parser("export", parents=[common], help="write a run as MCAP and/or CSV")
    export.add_argument("run_id", type=int, metavar="ID", help="the run's id")
    export.add_argument("--mcap", type=Path, metavar="FILE", help="write the run as MCAP")
    export.add_argument("--csv", type=Path, metavar="FILE", help="write its samples as CSV")
    p.set_defaults(run=run)


def run(args: argparse.Namespace) -> int:
    from pydantic import ValidationError

    from server.settings import load_settings
    from server.store import SAMPLE_COLUMNS, RunStore
    from shared.startup import given, invalid_settings

    try:
        settings = load_settings(**given(args, db_path="db"))
    except ValidationError as err:
        raise invalid_settings(err) from None
    db = settings.db_path
    if not db.is_file():
        raise InvalidParameter(f"no run store at {db} (pass --db PATH)")
    if args.action == "export" and args.mcap is None and args.csv is None:
        raise InvalidParameter("say what to write: --mcap FILE and/or --csv FILE")
    store = RunStore(db)
    try:
        if args.action == "list":
            for row in store.runs():
                print(
                    f"{row['run_id']:>5}  {row['ugv_id']:<10} {row['end_state'] or 'running':<14}"
                    f" {row['samples']:>6} samples"
                )
            return 0
        found = store.run(args.run_id)
        if found is None:
            raise InvalidParameter(f"no run {args.run_id} in {db}")
        if args.csv is not None:
            with args.csv.open("w", newline="") as out:
                writer = csv.DictWriter(out, fieldnames=list(SAMPLE_COLUMNS))
                writer.writeheader()
                writer.writerows(found["samples"])
            print(f"wrote run {args.run_id}'s {len(found['samples'])} samples to {args.csv}")
        if args.mcap is not None:
            from server.viz.recording import run_mcap

            data = run_mcap(store, args.run_id)
            assert data is not None  # it was found above
            args.mcap.write_bytes(data)
            print(
                f"wrote run {args.run_id} ({len(found['samples'])} control steps) as MCAP "
                f"to {args.mcap}"
            )
        return 0
    finally:
        store.close()
