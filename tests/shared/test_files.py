"""Reading a file a user named: never more than its limit, whatever size it reports."""

import os
import threading
from pathlib import Path

import pytest

from shared.errors import UnreadableInput
from shared.files import read_input


def feed(path: Path, size: int) -> threading.Thread:
    """A FIFO at ``path`` that reports 0 bytes and yields ``size``, written on a thread
    (as ``/dev/zero`` or a pipe does: its st_size says nothing)."""
    os.mkfifo(path)

    def write() -> None:
        # The reader may stop early; a broken pipe then is the point.
        try:
            with path.open("wb") as f:
                for _ in range(size // 65536):
                    f.write(b"\0" * 65536)
        except BrokenPipeError:
            pass

    thread = threading.Thread(target=write, daemon=True)
    thread.start()
    return thread


def test_a_file_that_reports_no_size_is_read_no_further_than_the_limit(tmp_path):
    pipe = tmp_path / "zero"
    writer = feed(pipe, 1024 * 1024)
    with pytest.raises(UnreadableInput, match="more than 64 KiB"):
        read_input(pipe, "a scenario", limit=65536)
    writer.join(timeout=10)


def test_dev_zero_is_refused_at_its_limit():
    with pytest.raises(UnreadableInput, match="more than 1000 bytes"):
        read_input(Path("/dev/zero"), "a scenario", limit=1000)


def test_a_file_within_its_limit_is_read_whole(tmp_path):
    path = tmp_path / "small"
    path.write_bytes(b"x" * 1024)
    assert read_input(path, limit=1024) == b"x" * 1024
    path.write_bytes(b"x" * 1025)
    with pytest.raises(UnreadableInput, match="1025 bytes; an image has at most 1 KiB"):
        read_input(path, limit=1024)
    with pytest.raises(UnreadableInput, match="is a directory"):
        read_input(tmp_path, limit=1024)
