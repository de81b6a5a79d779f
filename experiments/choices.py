"""The choices the experiments' commands offer, as plain data: a command's ``--help``
names them without loading the simulation (:mod:`experiments.run_types` and
:mod:`experiments.runner` re-export them, and the catalog's names are checked against
:data:`EXPERIMENT_NAMES` by the tests)."""

from __future__ import annotations

from typing import Literal

LinkCase = Literal["split", "camera", "command"]
LINK_CASES: tuple[LinkCase, ...] = ("split", "camera", "command")

# name -> (schedule the gain, predict the pose)
GSM_VARIANTS: dict[str, tuple[bool, bool]] = {
    "gsm": (True, False),
    "gsm+predict": (True, True),
    "predict": (False, True),
}

# The experiments of experiments.catalog, in the order ``ispace experiment all`` runs them.
EXPERIMENT_NAMES: tuple[str, ...] = (
    "lookahead",
    "dynamic-lookahead",
    "workspaces",
    "delay",
    "hpf-vs-fm",
    "turnaround",
    "unreachable",
    "cost",
    "gsm",
    "delay-curve",
    "moving",
    "fleet",
)
