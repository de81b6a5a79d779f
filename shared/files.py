"""Reading an input file a user named, with a size limit and one-line reasons."""

from __future__ import annotations

from pathlib import Path

from shared.errors import UnreadableInput

MAX_INPUT_BYTES = 64 * 1024 * 1024


def read_input(path: Path, what: str = "an image", limit: int = MAX_INPUT_BYTES) -> bytes:
    """The bytes of ``path`` (``what`` it should be, for the message); UnreadableInput,
    with the reason, when there are none or too many."""
    try:
        size = path.stat().st_size
        if size > limit:
            raise UnreadableInput(f"{path}: the file is {size} bytes; the limit is {limit}")
        return path.read_bytes()
    except FileNotFoundError as exc:
        raise UnreadableInput(f"{path}: no such file") from exc
    except IsADirectoryError as exc:
        raise UnreadableInput(f"{path}: is a directory, not {what}") from exc
    except OSError as exc:
        raise UnreadableInput(f"{path}: cannot be read ({exc.strerror or exc})") from exc
