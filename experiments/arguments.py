"""Value parsers for the commands' options: each refuses a bad value with a line that
says what was wanted (argparse prints it and exits 2)."""

from __future__ import annotations

import argparse
import math
import os
from pathlib import Path
from typing import Any

from shared.limits import MAX_HEADING_DEG


def number(low: float, high: float, open_low: bool = False) -> Any:
    """A number in [low, high] (or (low, high] with ``open_low``); NaN is refused."""

    def parse(text: str) -> float:
        try:
            value = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"expected a number, got {text!r}") from None
        above = value > low if open_low else value >= low
        if not (above and value <= high):  # NaN fails too
            bound = f"{'above' if open_low else 'at least'} {low:g} and at most {high:g}"
            raise argparse.ArgumentTypeError(f"must be {bound}, got {text!r}")
        return value

    return parse


def seed(text: str) -> int:
    """A simulation seed: a whole number in [0, 2**63)."""
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected a whole number, got {text!r}") from None
    if not 0 <= value < 2**63:
        raise argparse.ArgumentTypeError(f"a seed is a whole number >= 0, got {text!r}")
    return value


def writable_path(text: str) -> Path:
    """A file to write, checked when the option is read, before any work: in a folder
    that exists and may be written, and not itself a folder (nothing is made yet)."""
    problem = unwritable(Path(text))
    if problem is not None:
        raise argparse.ArgumentTypeError(problem)
    return Path(text)


def unwritable(path: Path) -> str | None:
    """Why the file ``path`` cannot be written, or None when it can (as far as can be
    told without writing it: a full disk shows only then)."""
    if path.is_dir():
        return f"{str(path)!r} is a directory, not a file to write"
    if not path.parent.is_dir():
        return f"the folder {str(path.parent)!r} does not exist"
    if path.exists():
        writable = os.access(path, os.W_OK)
    else:
        writable = os.access(path.parent, os.W_OK | os.X_OK)
    return None if writable else f"cannot write {str(path)!r} (permission denied)"


def floats(count: int, sep: str) -> Any:
    """``count`` finite numbers separated by ``sep`` (as in ``X,Y`` or ``WxH``)."""

    def parse(text: str) -> tuple[float, ...]:
        parts = text.lower().split(sep)
        try:
            values = tuple(float(v) for v in parts)
        except ValueError:
            raise argparse.ArgumentTypeError(
                f"expected {count} numbers separated by '{sep}', got {text!r}"
            ) from None
        if len(values) != count or not all(math.isfinite(v) for v in values):
            raise argparse.ArgumentTypeError(
                f"expected {count} numbers separated by '{sep}', got {text!r}"
            )
        return values

    return parse


def pose(text: str) -> tuple[float, float, float]:
    """``X,Y,THETA_DEG``: a position and a heading within a turn either way (a heading of
    1e308 degrees is no heading, and overflows when drawn)."""
    x, y, theta = floats(3, ",")(text)
    if not abs(theta) <= MAX_HEADING_DEG:
        raise argparse.ArgumentTypeError(
            f"the heading THETA_DEG must be from -{MAX_HEADING_DEG:g} to {MAX_HEADING_DEG:g} "
            f"degrees, got {text!r}"
        )
    return x, y, theta
