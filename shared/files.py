"""Reading an input file a user named, with a size limit and one-line reasons."""

from __future__ import annotations

import json
import os
from pathlib import Path
from typing import Any

from shared.errors import InvalidParameter, UnreadableInput

MAX_INPUT_BYTES = 64 * 1024 * 1024
# A whole number in a JSON file a person wrote: far more digits than any count or size
# needs, far fewer than Python's int-str limit (4300), which raises a bare ValueError.
MAX_JSON_INT_DIGITS = 100


def read_input(path: Path, what: str = "an image", limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of ``path`` (``what`` it should be, for the message); UnreadableInput,
    with the reason, when there are none or too many.

    At most ``limit + 1`` bytes are read, whatever size the file reports: a device or a
    pipe (``/dev/zero``, a FIFO) reports 0 and yields without end."""
    try:
        with path.open("rb") as f:
            size = os.fstat(f.fileno()).st_size
            if size > limit:
                raise UnreadableInput(f"{path}: {size} bytes; {what} has at most {_amount(limit)}")
            data = f.read(limit + 1)
    except FileNotFoundError as exc:
        raise UnreadableInput(f"{path}: no such file") from exc
    except IsADirectoryError as exc:
        raise UnreadableInput(f"{path}: is a directory, not {what}") from exc
    except OSError as exc:
        raise UnreadableInput(f"{path}: cannot be read ({exc.strerror or exc})") from exc
    if len(data) > limit:
        raise UnreadableInput(
            f"{path}: more than {_amount(limit)} (is it a device or a pipe?); {what} has at "
            f"most {_amount(limit)}"
        )
    return data


def _amount(size: int) -> str:
    """A byte count as a person reads it: 1 MiB, 64 MiB, 1000 bytes."""
    for unit, scale in (("GiB", 1 << 30), ("MiB", 1 << 20), ("KiB", 1 << 10)):
        if size >= scale and size % scale == 0:
            return f"{size // scale} {unit}"
    return f"{size} bytes"


def _whole_number(text: str) -> int:
    digits = len(text.lstrip("-"))
    if digits > MAX_JSON_INT_DIGITS:
        raise InvalidParameter(
            f"a whole number of {digits} digits (at most {MAX_JSON_INT_DIGITS} are read)"
        )
    return int(text)


def parse_json(data: str | bytes, what: str = "a file") -> Any:
    """The JSON value in ``data`` (the text of ``what``); InvalidParameter with the reason
    (not JSON, nested too deeply, a whole number too long to read), never a bare
    ValueError or RecursionError."""
    try:
        return json.loads(data, parse_int=_whole_number)
    except InvalidParameter:
        raise
    except RecursionError:
        raise InvalidParameter(f"nested too deeply to be {what}") from None
    except ValueError as exc:  # JSONDecodeError and UnicodeDecodeError are ValueErrors
        raise InvalidParameter(f"not valid JSON ({exc})") from None
