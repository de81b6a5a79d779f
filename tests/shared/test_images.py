import contextlib
import struct
import time
import zlib
from collections.abc import Iterator
from typing import Any
from unittest import mock

import cv2
import numpy as np
import pytest

from shared import images
from shared.errors import BadImage
from shared.images import declared_size, decode_image

# "Quickly": the refusals read a few headers, in well under a millisecond; the walks
# they replace took 9.5-23 s. 0.5 s is a margin of hundreds of times over the refusal,
# which no busy machine eats, and still tens of times under the old walk.
QUICK_S = 0.5


def png_bytes(array: np.ndarray[Any, Any]) -> bytes:
    ok, data = cv2.imencode(".png", array)
    assert ok
    return bytes(data.tobytes())


def test_decodes_png_and_jpeg() -> None:
    image = np.zeros((30, 40, 3), np.uint8)
    image[10:20, 10:30] = (10, 200, 30)
    assert decode_image(png_bytes(image)).shape == (30, 40, 3)
    _, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert decode_image(jpg.tobytes()).shape == (30, 40, 3)


def test_gray_sixteen_bit_and_alpha_are_normalised() -> None:
    gray = np.full((8, 9), 40000, np.uint16)
    out = decode_image(png_bytes(gray))
    assert out.dtype == np.uint8 and out.shape == (8, 9) and out[0, 0] == 40000 // 257
    bgra = np.zeros((5, 6, 4), np.uint8)
    assert decode_image(png_bytes(bgra)).shape == (5, 6, 3)


def huge_png_header(width: int, height: int) -> bytes:
    ihdr = struct.pack(">IIBBBBB", width, height, 8, 0, 0, 0, 0)
    chunk = b"IHDR" + ihdr
    return (
        b"\x89PNG\r\n\x1a\n"
        + struct.pack(">I", len(ihdr))
        + chunk
        + struct.pack(">I", zlib.crc32(chunk))
    )


@pytest.mark.parametrize(
    ("data", "match"),
    [
        (b"", "empty"),
        (b"GIF89a....", "neither PNG nor JPEG"),
        (huge_png_header(100_000, 100_000), "declares 100000x100000"),
        (b"\x89PNG\r\n\x1a\n\x00\x00", "truncated"),
        (b"\xff\xd8\xff\xe0" + b"\x00" * 40, "corrupt"),
    ],
)
def test_bad_images(data: bytes, match: str) -> None:
    with pytest.raises(BadImage, match=match):
        decode_image(data)


def test_oversized_payload(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(images, "MAX_IMAGE_BYTES", 100)
    with pytest.raises(BadImage, match="limit"):
        decode_image(png_bytes(np.zeros((50, 50), np.uint8)))


def test_jpeg_declared_size_is_read_before_decoding() -> None:
    ok, jpg = cv2.imencode(".jpg", np.zeros((30, 40, 3), np.uint8))
    assert ok
    assert declared_size(jpg.tobytes()) == (40, 30)


# Hostile and unusual headers. A test that must show an image is refused *before* it is
# decoded swaps the decoder for one that fails the test when called.


def jpeg_bytes(array: np.ndarray[Any, Any], *params: int) -> bytes:
    ok, data = cv2.imencode(".jpg", array, list(params))
    assert ok
    return bytes(data.tobytes())


def png_chunk(kind: bytes, payload: bytes) -> bytes:
    return (
        struct.pack(">I", len(payload))
        + kind
        + payload
        + struct.pack(">I", zlib.crc32(kind + payload))
    )


@contextlib.contextmanager
def decoder_not_called() -> Iterator[None]:
    def refuse(*args: object) -> None:
        raise AssertionError("the image reached the decoder")

    with mock.patch.object(cv2, "imdecode", refuse):
        yield


def fill_bomb() -> bytes:
    """The review's 632-byte JPEG: one fill byte before a SOF declaring 20000x20000."""
    data = bytearray(jpeg_bytes(np.zeros((16, 16, 3), np.uint8)))
    i = data.find(b"\xff\xc0")
    data[i + 5 : i + 9] = struct.pack("!HH", 20000, 20000)
    data[i:i] = b"\xff"
    return bytes(data)


def test_fill_byte_bomb_is_refused_quickly_before_decoding() -> None:
    bomb = fill_bomb()
    assert len(bomb) < 1000
    assert declared_size(bomb) == (20000, 20000)
    start = time.perf_counter()
    with decoder_not_called(), pytest.raises(BadImage, match="declares 20000x20000 px"):
        decode_image(bomb)
    assert time.perf_counter() - start < QUICK_S


def test_fill_bytes_before_markers_are_legal() -> None:
    image = np.zeros((30, 40, 3), np.uint8)
    image[5:25, 10:30] = (0, 0, 255)
    data = jpeg_bytes(image)
    for marker in (b"\xff\xc0", b"\xff\xdb", b"\xff\xda"):  # SOF, DQT, SOS
        i = data.find(marker)
        data = data[:i] + b"\xff" * 7 + data[i:]
    assert declared_size(data) == (40, 30)
    out = decode_image(data)
    assert out.shape == (30, 40, 3) and [int(v) for v in out[15, 20]] == pytest.approx(
        [0, 0, 255], abs=8
    )


def test_progressive_jpeg_sof2() -> None:
    image = np.zeros((30, 40, 3), np.uint8)
    image[:, 20:] = 200
    data = jpeg_bytes(image, cv2.IMWRITE_JPEG_PROGRESSIVE, 1)
    assert b"\xff\xc2" in data and b"\xff\xc0" not in data
    assert declared_size(data) == (40, 30)
    out = decode_image(data, expected_size=(40, 30))
    assert out.shape == (30, 40, 3) and abs(int(out[10, 30, 0]) - 200) < 8


def test_gray_jpeg() -> None:
    assert decode_image(jpeg_bytes(np.full((7, 9), 90, np.uint8))).shape == (7, 9)


def without_segment(data: bytes, marker: bytes) -> bytes:
    i = data.find(marker)
    length = int.from_bytes(data[i + 2 : i + 4], "big")
    return data[:i] + data[i + 2 + length :]


def with_u16(data: bytes, at: int, value: int) -> bytes:
    return data[:at] + struct.pack(">H", value) + data[at + 2 :]


def jpeg_cases() -> list[tuple[str, bytes, str]]:
    good = jpeg_bytes(np.zeros((30, 40, 3), np.uint8))
    sof = good.find(b"\xff\xc0")
    app0 = good.find(b"\xff\xe0")
    return [
        ("no SOF", without_segment(good, b"\xff\xc0"), "SOS marker at byte .* before any frame"),
        ("ends before SOF", good[:sof], "ends at byte .* before its frame header"),
        ("EOI before SOF", good[:sof] + b"\xff\xd9", "EOI marker at byte .* before any frame"),
        ("length past the end", with_u16(good, app0 + 2, 0xFFFF), "claims 65535 bytes"),
        ("length below 2", with_u16(good, app0 + 2, 1), "has length 1, less than"),
        ("cut inside a length", good[: sof + 3], "ends inside the length of marker 0xC0"),
        ("SOF too short", with_u16(good, sof + 2, 5)[: sof + 7], "too short to hold a size"),
        ("zero width", with_u16(good, sof + 7, 0), "declares 0x30 px; width and height"),
        ("zero height", with_u16(good, sof + 5, 0), "declares 40x0 px"),
        ("stuffed zero", good[:sof] + b"\xff\x00" + good[sof:], "0xFF00 at byte .* not a marker"),
        ("garbage between", good[:sof] + b"\x00" + good[sof:], "0x00 where a marker"),
    ]


@pytest.mark.parametrize(
    ("data", "match"), [c[1:] for c in jpeg_cases()], ids=[c[0] for c in jpeg_cases()]
)
def test_jpeg_whose_size_cannot_be_read_is_refused_before_decoding(data: bytes, match: str) -> None:
    with pytest.raises(BadImage, match=match):
        declared_size(data)
    with decoder_not_called(), pytest.raises(BadImage, match=match):
        decode_image(data)


def png_cases() -> list[tuple[str, bytes, str]]:
    good = png_bytes(np.zeros((6, 5), np.uint8))
    ihdr = struct.pack(">IIBBBBB", 5, 6, 8, 0, 0, 0, 0)
    tail = good[33:]
    sig = b"\x89PNG\r\n\x1a\n"
    return [
        ("IHDR missing", sig + tail, "first chunk is b'IDAT', not IHDR"),
        ("IHDR renamed", sig + png_chunk(b"IHDX", ihdr) + tail, "first chunk is b'IHDX'"),
        ("IHDR too long", sig + png_chunk(b"IHDR", ihdr + b"\0") + tail, "IHDR chunk is 14 bytes"),
        ("zero width", sig + png_chunk(b"IHDR", b"\0" * 4 + ihdr[4:]) + tail, "declares 0x6 px"),
        (
            "width 2**31",
            sig + png_chunk(b"IHDR", struct.pack(">I", 2**31) + ihdr[4:]) + tail,
            "at most 2147483647",
        ),
    ]


@pytest.mark.parametrize(
    ("data", "match"), [c[1:] for c in png_cases()], ids=[c[0] for c in png_cases()]
)
def test_png_whose_size_cannot_be_read_is_refused_before_decoding(data: bytes, match: str) -> None:
    with pytest.raises(BadImage, match=match):
        declared_size(data)
    with decoder_not_called(), pytest.raises(BadImage, match=match):
        decode_image(data)


@pytest.mark.parametrize("kind", [b"tEXt", b"PLTE", b"tRNS", b"IEND", b"fdAT", b"IDAT"])
def test_png_chunk_claiming_more_than_the_data_is_refused_before_decoding(kind: bytes) -> None:
    """OpenCV allocates a claimed chunk length before reading it: 4 GiB for this one."""
    good = png_bytes(np.zeros((16, 16), np.uint8))
    data = good[:33] + struct.pack(">I", 0xFFFFFFF0) + kind + b"\0" * 16
    assert declared_size(data) == (16, 16)
    with decoder_not_called(), pytest.raises(BadImage, match="claims 4294967280 bytes"):
        decode_image(data)


def test_png_without_iend_is_refused_before_decoding() -> None:
    good = png_bytes(np.zeros((16, 16), np.uint8))
    with decoder_not_called(), pytest.raises(BadImage, match="without an IEND"):
        decode_image(good[:-12])


def test_png_chunks_after_iend_are_ignored() -> None:
    good = png_bytes(np.zeros((16, 16), np.uint8))
    assert decode_image(good + b"trailing junk").shape == (16, 16)


def test_jpeg_with_too_many_scans_is_refused_before_decoding() -> None:
    data = jpeg_bytes(np.zeros((8, 8), np.uint8), cv2.IMWRITE_JPEG_PROGRESSIVE, 1)
    first = data.find(b"\xff\xda")
    scans = data[first:-2]
    assert decode_image(data[:first] + scans * 2 + b"\xff\xd9").shape == (8, 8)
    many = data[:first] + scans * (images.MAX_JPEG_SCANS // scans.count(b"\xff\xda") + 1)
    with decoder_not_called(), pytest.raises(BadImage, match="scans; the limit is"):
        decode_image(many + b"\xff\xd9")


def test_expected_size_mismatch_is_refused_before_decoding() -> None:
    data = jpeg_bytes(np.zeros((30, 40, 3), np.uint8))
    with (
        decoder_not_called(),
        pytest.raises(BadImage, match="declares 40x30 px; 30x40 px is expected"),
    ):
        decode_image(data, expected_size=(30, 40))
    with decoder_not_called(), pytest.raises(BadImage, match="declares 20000x20000 px; 16x16"):
        decode_image(fill_bomb(), expected_size=(16, 16))


def test_expected_size_match_is_accepted() -> None:
    image = np.zeros((30, 40, 3), np.uint8)
    assert decode_image(jpeg_bytes(image), expected_size=(40, 30)).shape == (30, 40, 3)
    assert decode_image(png_bytes(image), expected_size=(40, 30)).shape == (30, 40, 3)


def test_decoded_size_must_match_the_declared_size() -> None:
    data = jpeg_bytes(np.zeros((30, 40, 3), np.uint8))
    with (
        mock.patch.object(cv2, "imdecode", lambda *a: np.zeros((31, 40, 3), np.uint8)),
        pytest.raises(BadImage, match="declares 40x30 px but decodes to 40x31 px"),
    ):
        decode_image(data)


def test_decoder_exception_becomes_bad_image() -> None:
    def fail(*args: object) -> None:
        raise cv2.error("size exceeds the limit")

    with mock.patch.object(cv2, "imdecode", fail), pytest.raises(BadImage, match="limit"):
        decode_image(png_bytes(np.zeros((4, 4), np.uint8)))


def test_jpeg_with_too_many_segments_before_its_frame_is_refused_quickly() -> None:
    """Each segment is a step of a Python walk: 32 MiB of empty ones took 23 s."""
    data = jpeg_bytes(np.zeros((8, 8), np.uint8))
    comment = b"\xff\xfe\x00\x02"  # an empty COM segment
    few = data[:2] + comment * (images.MAX_JPEG_SEGMENTS - 10) + data[2:]
    assert decode_image(few).shape == (8, 8)
    many = data[:2] + comment * images.MAX_JPEG_SEGMENTS + data[2:]
    start = time.perf_counter()
    with decoder_not_called(), pytest.raises(BadImage, match="more than 4096 marker segments"):
        decode_image(many)
    assert time.perf_counter() - start < QUICK_S


def test_png_with_too_many_chunks_is_refused_quickly() -> None:
    data = png_bytes(np.zeros((8, 8), np.uint8))
    empty = png_chunk(b"zzZz", b"")  # an empty ancillary chunk, which decoders skip
    few = data[:33] + empty * 1000 + data[33:]
    assert decode_image(few).shape == (8, 8)
    many = data[:33] + empty * images.MAX_PNG_CHUNKS + data[33:]
    start = time.perf_counter()
    with decoder_not_called(), pytest.raises(BadImage, match="more than 65536 chunks"):
        decode_image(many)
    assert time.perf_counter() - start < QUICK_S
