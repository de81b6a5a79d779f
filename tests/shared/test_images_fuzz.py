"""Mutated headers of real PNGs and JPEGs against the real decoder.

The invariant: ``decode_image`` either refuses an input with BadImage, or returns an
array of exactly the size ``declared_size`` reads, within MAX_IMAGE_PIXELS; and whatever
it lets through to OpenCV, OpenCV decodes to that declared size (or fails), so that the
size checked before decoding is the size that is allocated; nor may the process's peak
memory jump while one input is handled. Any other exception fails.
Runs are derandomized so that CI sees the same inputs every time.
"""

from __future__ import annotations

import re
import resource
import struct
import zlib
from collections.abc import Iterator
from contextlib import contextmanager
from typing import Any
from unittest import mock

import cv2
import numpy as np
import pytest
from hypothesis import HealthCheck, event, given, settings
from hypothesis import strategies as st

from shared.errors import BadImage
from shared.images import MAX_IMAGE_PIXELS, declared_size, decode_image

FUZZ = settings(
    derandomize=True,
    max_examples=300,
    deadline=None,
    database=None,
    suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large],
)

_SOF_RE = re.compile(rb"\xff+[\xc0-\xc3\xc5-\xc7\xc9-\xcb\xcd-\xcf]")


def _jpeg(array: np.ndarray[Any, Any], *params: int) -> bytes:
    ok, data = cv2.imencode(".jpg", array, list(params))
    assert ok
    return bytes(data.tobytes())


def _png(array: np.ndarray[Any, Any]) -> bytes:
    ok, data = cv2.imencode(".png", array)
    assert ok
    return bytes(data.tobytes())


def _noise(*shape: int, dtype: type = np.uint8, high: int = 256) -> np.ndarray[Any, Any]:
    return np.random.default_rng(sum(shape)).integers(0, high, shape).astype(dtype)


JPEGS = [
    _jpeg(_noise(13, 19, 3), cv2.IMWRITE_JPEG_QUALITY, 90),
    _jpeg(_noise(11, 8)),
    _jpeg(_noise(16, 16, 3), cv2.IMWRITE_JPEG_PROGRESSIVE, 1),
    _jpeg(_noise(24, 17, 3), cv2.IMWRITE_JPEG_RST_INTERVAL, 1),
]
PNGS = [
    _png(_noise(7, 9)),
    _png(_noise(10, 12, 3)),
    _png(_noise(5, 6, 4)),
    _png(_noise(4, 5, dtype=np.uint16, high=65536)),
]


def _header_end(jpeg: bytes) -> int:
    """End of the first SOS segment: the tables and frame header that mutations target."""
    sos = jpeg.find(b"\xff\xda")
    return sos + 2 + int.from_bytes(jpeg[sos + 2 : sos + 4], "big")


# Sides: mostly small, so that what the decoder accepts decodes fast; some at limits.
SIDES = st.one_of(
    st.integers(0, 80),
    st.sampled_from([0, 1, 255, 256, 4096, 4097, 20000, 65535]),
)
PNG_SIDES = st.one_of(
    st.integers(0, 12),  # within the seeds' sizes: libpng then finds enough data to decode
    st.integers(0, 80),
    st.sampled_from([0, 1, 1 << 20, (1 << 20) + 1, 2**31 - 1, 2**31, 2**32 - 1]),
)
MARKERS = st.sampled_from([*range(0xC0, 0xD0), 0xD8, 0xD9, 0xDA, 0xDB, 0xE0, 0xFE, 0x01, 0xD0, 0])
PNG_KINDS = st.sampled_from(
    [
        b"IHDR",
        b"IDAT",
        b"IEND",
        b"tEXt",
        b"PLTE",
        b"tRNS",
        b"fdAT",
        b"acTL",
        b"fcTL",
        b"bKGD",
        b"zzZz",
    ]
)
LENGTHS = st.one_of(
    st.integers(0, 70000),
    st.sampled_from([0, 13, 0xFFFF, 2**31 - 1, 2**31, 0xFFFFFFF0, 0xFFFFFFFF]),
)


def _put(data: bytes, at: int, new: bytes) -> bytes:
    return data[:at] + new + data[at + len(new) :]


def _mutate_common(data: bytes, draw: st.DataObject, limit: int) -> bytes:
    """Byte flips, inserted bytes and truncation: damage any format can suffer."""
    op = draw.draw(st.sampled_from(["set", "insert", "truncate"]))
    at = draw.draw(st.integers(0, max(min(limit, len(data)) - 1, 0)))
    if op == "set":
        return _put(data, at, bytes([draw.draw(st.integers(0, 255))]))
    if op == "insert":
        return data[:at] + draw.draw(st.binary(min_size=1, max_size=8)) + data[at:]
    return data[:at]


def _mutate_jpeg(data: bytes, draw: st.DataObject, limit: int) -> bytes:
    """One mutation aimed at the JPEG marker structure."""
    op = draw.draw(st.sampled_from(["common", "fill", "sof", "segment", "length"]))
    marks = [m.start() for m in re.finditer(rb"\xff", data[:limit])]
    if op == "common" or not marks:
        return _mutate_common(data, draw, limit)
    at = draw.draw(st.sampled_from(marks))
    if op == "fill":
        return data[:at] + b"\xff" * draw.draw(st.integers(1, 16)) + data[at:]
    if op == "sof":
        sof = _SOF_RE.search(data)
        if sof is None:
            return data
        dims = struct.pack(">HH", draw.draw(SIDES), draw.draw(SIDES))
        return _put(data, sof.end() + 3, dims)
    if op == "segment":
        marker = draw.draw(MARKERS)
        body = struct.pack(">BHHB", 8, draw.draw(SIDES), draw.draw(SIDES), 1) + b"\x01\x11\x00"
        length = draw.draw(st.one_of(st.just(len(body) + 2), st.integers(0, 0xFFFF)))
        return data[:at] + bytes([0xFF, marker]) + struct.pack(">H", length) + body + data[at:]
    return _put(data, at + 2, struct.pack(">H", draw.draw(st.integers(0, 0xFFFF))))


def _chunk_starts(data: bytes) -> list[int]:
    """Where the chunks of a PNG start, as far as their lengths can be followed."""
    starts, i = [], 8
    while i + 8 <= len(data):
        starts.append(i)
        i += 12 + int.from_bytes(data[i : i + 4], "big")
    return starts


def _mutate_png(data: bytes, draw: st.DataObject) -> bytes:
    """One mutation aimed at the PNG chunk structure."""
    op = draw.draw(st.sampled_from(["common", "ihdr", "length", "chunk"]))
    starts = _chunk_starts(data)
    if op == "common" or not starts:
        return _mutate_common(data, draw, len(data))
    if op == "ihdr":
        fields = struct.pack(">II", draw.draw(PNG_SIDES), draw.draw(PNG_SIDES))
        data = _put(data, 16, fields)
        return data
    # Chunks go after IHDR: one before it is the "IHDR missing" case, tested apart.
    at = draw.draw(st.sampled_from(starts[1:] or starts))
    if op == "length":
        return _put(data, at, struct.pack(">I", draw.draw(LENGTHS)))
    kind = draw.draw(PNG_KINDS)
    payload = draw.draw(st.binary(max_size=40))
    claimed = draw.draw(st.one_of(st.just(len(payload)), LENGTHS))
    crc = struct.pack(">I", zlib.crc32(kind + payload))
    return data[:at] + struct.pack(">I", claimed) + kind + payload + crc + data[at:]


def _with_valid_crcs(data: bytes) -> bytes:
    """Every chunk that fits given a valid CRC, so that damage reaches libpng's parser
    instead of stopping at its CRC check."""
    for at in _chunk_starts(data):
        end = at + 8 + int.from_bytes(data[at : at + 4], "big")
        if end + 4 <= len(data):
            data = _put(data, end, struct.pack(">I", zlib.crc32(data[at + 4 : end])))
    return data


@contextmanager
def _decoder_spy() -> Iterator[list[tuple[int, ...] | None]]:
    """The shapes the real decoder returns to decode_image, in call order."""
    shapes: list[tuple[int, ...] | None] = []
    real = cv2.imdecode

    def spy(buf: np.ndarray[Any, Any], flags: int) -> Any:
        out = real(buf, flags)
        shapes.append(None if out is None else tuple(out.shape))
        return out

    with mock.patch.object(cv2, "imdecode", spy):
        yield shapes


def _peak_rss() -> int:
    """The process's peak resident memory in bytes (Linux reports KiB)."""
    return resource.getrusage(resource.RUSAGE_SELF).ru_maxrss * 1024


# Far above what any image within MAX_IMAGE_PIXELS costs (4096x4096 BGR is 48 MiB), far
# below what a misread header costs (the 632-byte bomb took 2.4 GB). A peak reached
# earlier in the process hides growth below it, so this can only miss, never misfire.
PEAK_GROWTH_LIMIT = 512 * 1024 * 1024


def _check_invariant(data: bytes) -> None:
    """Refused with BadImage, or decoded to exactly the declared size; and the decoder,
    when reached, made that size (the spy sees it before decode_image's own check could
    hide a disagreement) without the process's peak memory jumping."""
    try:
        size: tuple[int, int] | None = declared_size(data)
    except BadImage:
        size = None
    peak = _peak_rss()
    with _decoder_spy() as decoded:
        try:
            out = decode_image(data)
        except BadImage:
            out = None
    assert _peak_rss() - peak < PEAK_GROWTH_LIMIT, f"decoding {len(data)} bytes cost GBs"
    event("decoded" if out is not None else "decoder failed" if decoded else "refused")
    if size is None:
        assert out is None and not decoded, "an image without a readable size was decoded"
        return
    width, height = size
    assert width >= 1 and height >= 1
    if decoded:
        assert width * height <= MAX_IMAGE_PIXELS
        assert decoded[0] is None or decoded[0][:2] == (height, width), (
            f"declared {width}x{height}, decoder made {decoded[0]}"
        )
    if out is not None:
        assert decoded, "decode_image returned pixels without decoding"
        assert out.dtype == np.uint8
        assert out.shape[:2] == (height, width)
        assert out.ndim == 2 or out.shape[2] == 3


@FUZZ
@given(seed=st.sampled_from(JPEGS), draw=st.data())
def test_mutated_jpeg_headers(seed: bytes, draw: st.DataObject) -> None:
    data, limit = seed, _header_end(seed)
    for _ in range(draw.draw(st.integers(1, 3))):
        data = _mutate_jpeg(data, draw, limit)
    _check_invariant(data)


@FUZZ
@given(seed=st.sampled_from(PNGS), draw=st.data())
def test_mutated_png_headers(seed: bytes, draw: st.DataObject) -> None:
    data = seed
    for _ in range(draw.draw(st.integers(1, 3))):
        data = _mutate_png(data, draw)
    if draw.draw(st.booleans()):
        data = _with_valid_crcs(data)
    _check_invariant(data)


FOCUSED = settings(FUZZ, max_examples=150)


@FOCUSED
@given(
    seed=st.sampled_from(JPEGS),
    fills=st.lists(st.integers(0, 20), min_size=12, max_size=12),
    width=SIDES,
    height=SIDES,
)
def test_fill_runs_and_frame_sizes(seed: bytes, fills: list[int], width: int, height: int) -> None:
    """The review's bomb class, every time: fill runs before the markers of the header
    and any frame size; the size read must be the size the decoder makes."""
    sof = _SOF_RE.search(seed)
    assert sof is not None
    data = _put(seed, sof.end() + 3, struct.pack(">HH", width, height))
    marks = [m.start() for m in re.finditer(rb"\xff(?!\x00)", data[: _header_end(seed)])]
    for at, count in reversed(list(zip(marks[1:], fills, strict=False))):
        data = data[:at] + b"\xff" * count + data[at:]
    _check_invariant(data)


@FOCUSED
@given(
    seed=st.sampled_from(PNGS),
    kind=PNG_KINDS,
    claimed=LENGTHS,
    after=st.integers(1, 3),
    payload=st.binary(max_size=16),
)
def test_chunk_lengths(seed: bytes, kind: bytes, claimed: int, after: int, payload: bytes) -> None:
    """A chunk of any kind and claimed length after IHDR: OpenCV allocates what a chunk
    claims, so a claim the data does not hold must be refused before decoding."""
    starts = _chunk_starts(seed)
    at = starts[min(after, len(starts) - 1)]
    crc = struct.pack(">I", zlib.crc32(kind + payload))
    _check_invariant(seed[:at] + struct.pack(">I", claimed) + kind + payload + crc + seed[at:])


@FUZZ
@given(
    prefix=st.sampled_from([b"\x89PNG\r\n\x1a\n", b"\xff\xd8\xff", b"\xff\xd8", b""]),
    rest=st.binary(max_size=64),
)
def test_declared_size_of_arbitrary_bytes(prefix: bytes, rest: bytes) -> None:
    """Reading a header never fails other than with BadImage, nor returns a side of 0."""
    try:
        width, height = declared_size(prefix + rest)
    except BadImage as err:
        assert str(err)
    else:
        assert width >= 1 and height >= 1


@pytest.mark.parametrize("seed", JPEGS + PNGS)
def test_seeds_decode_to_their_declared_size(seed: bytes) -> None:
    """Unmutated, every seed decodes: the fuzzing starts from images that work."""
    width, height = declared_size(seed)
    assert decode_image(seed, expected_size=(width, height)).shape[:2] == (height, width)
