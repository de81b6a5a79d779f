"""The ``ispace`` command: one entry point, a subcommand per job.

Subcommands live in their own modules and register themselves here; typed errors
become a one-line message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from experiments import calibrate_gsm, experiment_command, simulate_command
from netem import command as netem_command
from server import demo, plan_command, process_commands
from shared.errors import IspaceError

EXIT_BAD_INPUT = 2


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(
        prog="ispace",
        description="ispace-nav: delay-tolerant UGV navigation with a harmonic potential field",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    plan_command.register(sub)
    simulate_command.register(sub)
    experiment_command.register(sub)
    calibrate_gsm.register(sub)
    netem_command.register(sub)
    process_commands.register(sub)
    demo.register(sub)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    parser = build_parser()
    args = parser.parse_args(argv)
    try:
        return int(args.run(args))
    except IspaceError as err:
        print(f"ispace {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130


if __name__ == "__main__":
    sys.exit(main())
