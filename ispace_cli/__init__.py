"""The ``ispace`` command: one entry point, a subcommand per job, each loaded lazily.

This package sits above every other: it names each subcommand's module as a string and
imports only the one chosen, so ``ispace ugv`` loads ``ugv_client`` (and ``shared``)
and nothing of the server, the experiments, matplotlib or numba. Each command module
defines ``register(sub)``, which adds its parser to the subparsers ``sub`` and sets
``run``; its implementation is imported inside ``run``. Typed errors become a one-line
message on stderr and exit status 2, never a traceback.
"""

from __future__ import annotations

import argparse
import importlib
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from shared.errors import IspaceError

EXIT_BAD_INPUT = 2


@dataclass(frozen=True)
class Command:
    module: str  # defines register(sub)
    help: str  # the line in ``ispace --help``, as the module's own parser has it


COMMANDS: dict[str, Command] = {
    "plan": Command(
        "experiments.plan_command",
        "solve the harmonic potential field of a map and check its guidance",
    ),
    "simulate": Command(
        "experiments.simulate_command",
        "run the closed loop (camera, server, UGV) in virtual time",
    ),
    "experiment": Command(
        "experiments.experiment_command",
        "reproduce the paper's experiments (tables, CSV, plots)",
    ),
    "calibrate-gsm": Command(
        "experiments.calibrate_gsm", "compute the GSM gain table (virtual-time sweep)"
    ),
    "netem": Command(
        "netem.command",
        "run a TCP proxy that adds netem-style delay, jitter, rate and loss",
    ),
    "server": Command(
        "server.command",
        "run the controller server (FastAPI + WebSockets; vision, planning, control)",
    ),
    "runs": Command(
        "server.runs_command",
        "list the stored runs, or export one as MCAP (Foxglove) or CSV",
    ),
    "ugv": Command(
        "ugv_client.command",
        "run the simulated UGV (kinematics, command intake, true-pose endpoint)",
    ),
    "camera": Command(
        "camera_sim.command",
        "run the simulated overhead camera, or save its view of the empty workspace",
    ),
    "demo": Command(
        "experiments.demo_command",
        "run server, UGV and camera locally and drive to a goal",
    ),
}


def build_parser(chosen: str | None = None) -> argparse.ArgumentParser:
    """The parser, with the full definition of the ``chosen`` command only: the others
    are listed by name and help line, without importing their modules."""
    parser = argparse.ArgumentParser(
        prog="ispace",
        description="ispace-nav: delay-tolerant UGV navigation with a harmonic potential field",
    )
    sub = parser.add_subparsers(dest="command", metavar="COMMAND", required=True)
    for name, command in COMMANDS.items():
        if name == chosen:
            importlib.import_module(command.module).register(sub)
        else:
            sub.add_parser(name, help=command.help)
    return parser


def main(argv: Sequence[str] | None = None) -> int:
    args_in = list(sys.argv[1:] if argv is None else argv)
    chosen = args_in[0] if args_in and args_in[0] in COMMANDS else None
    args = build_parser(chosen).parse_args(args_in)
    try:
        return int(args.run(args))
    except IspaceError as err:
        print(f"ispace {args.command}: error: {err}", file=sys.stderr)
        return EXIT_BAD_INPUT
    except KeyboardInterrupt:
        return 130
