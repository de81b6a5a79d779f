"""Decoding of uploaded or captured images, with limits that keep a hostile input small.

An image's cost is set by the size its header declares, not by its length in bytes: a
632-byte JPEG can declare 20000x20000 px and make the decoder allocate gigabytes. So the
header is read here first, as strictly as the PNG and JPEG standards allow, and an image
whose size cannot be read, or is too large, or is not the size the caller expects, is
refused with :class:`BadImage` before any pixel is decoded. The structure the decoder
reads before allocating (PNG chunk lengths, the number of JPEG scans) is checked too,
since OpenCV trusts it: a PNG chunk that claims 4 GiB makes it allocate 4 GiB.
"""

from __future__ import annotations

import re

import cv2
import numpy as np
import numpy.typing as npt

from shared.errors import BadImage

MAX_IMAGE_BYTES = 32 * 1024 * 1024
MAX_IMAGE_PIXELS = 4096 * 4096
# Each scan of a progressive JPEG revisits every block of the image, so a small file of
# many tiny scans costs seconds to minutes of CPU. Encoders write about 10 (libjpeg's
# default script); 100 leaves ample room for tuned scripts.
MAX_JPEG_SCANS = 100
# The headers are walked here in Python, one step per segment or chunk, so their number
# is capped to keep that walk to milliseconds (32 MiB of empty segments took 23 s). Real
# files stay far below: a JPEG's segments before its frame header are a few tables and
# metadata (at most 512 can be full-size in MAX_IMAGE_BYTES); a PNG's chunks are mostly
# IDAT of 8 KiB or more (4096 fill MAX_IMAGE_BYTES).
MAX_JPEG_SEGMENTS = 4096
MAX_PNG_CHUNKS = 65536

_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG = b"\xff\xd8\xff"
_REEXPORT = "re-export it as a standard PNG or JPEG"

# PNG (ISO/IEC 15948): a chunk is length (4), type (4), data, CRC (4); lengths and image
# dimensions are at most 2**31 - 1; IHDR comes first and has 13 data bytes.
_PNG_MAX_UINT = 2**31 - 1
_PNG_IHDR_LENGTH = 13
_PNG_HEADER_END = len(_PNG) + 12 + _PNG_IHDR_LENGTH

# JPEG (ITU T.81, B.1.1): frame headers of every coding process. C4 (DHT), C8 (JPG) and
# CC (DAC) share the range but are not frame headers.
_SOF = frozenset({0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB, 0xCD, 0xCE, 0xCF})
# Markers that stand alone, with no length after them: TEM, RST0-7, SOI (EOI is handled
# apart, since it ends the image).
_STANDALONE = frozenset({0x01, 0xD8, *range(0xD0, 0xD8)})
_EOI, _SOS = 0xD9, 0xDA
# A SOF segment holds length (2), precision (1), height (2), width (2) and Nf (1) at least.
_SOF_MIN_LENGTH = 8
_FILL = re.compile(rb"\xff+")


def decode_image(
    data: bytes, *, expected_size: tuple[int, int] | None = None
) -> npt.NDArray[np.uint8]:
    """Decode PNG or JPEG bytes to a BGR (or gray) uint8 array.

    Everything that sets the cost of decoding is checked before decoding, so that a huge,
    malformed or non-image payload is refused without allocating its pixels.
    ``expected_size`` is (width, height): camera frames must be the workspace's size, and
    one that is not is refused before decoding rather than after. The decoded array is
    checked against the declared size too, so that a header this module misreads cannot
    hand the caller an image of another size.
    """
    if not data:
        raise BadImage("the image is empty (0 bytes)")
    if len(data) > MAX_IMAGE_BYTES:
        raise BadImage(f"the image is {len(data)} bytes; the limit is {MAX_IMAGE_BYTES}")
    width, height = declared_size(data)
    if expected_size is not None and (width, height) != tuple(expected_size):
        want_w, want_h = expected_size
        raise BadImage(f"the image declares {width}x{height} px; {want_w}x{want_h} px is expected")
    if width * height > MAX_IMAGE_PIXELS:
        raise BadImage(
            f"the image declares {width}x{height} px; the limit is {MAX_IMAGE_PIXELS} pixels"
        )
    _check_structure(data)
    try:
        image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    except cv2.error as err:
        # OpenCV refuses some sizes itself (a side over 2**20 px) by raising.
        raise BadImage(f"the image could not be decoded ({width}x{height} px): {err}") from err
    if image is None or image.size == 0:
        raise BadImage("the image is corrupt: it could not be decoded")
    if image.shape[:2] != (height, width):
        raise BadImage(
            f"the image is corrupt: it declares {width}x{height} px but decodes to "
            f"{image.shape[1]}x{image.shape[0]} px"
        )
    if image.dtype != np.uint8:
        # Integer division keeps a 16-bit image in 16 bits while scaling (floats would
        # take 4x the memory) and equals the truncated float quotient.
        image = (
            (image // 257).astype(np.uint8) if image.dtype == np.uint16 else image.astype(np.uint8)
        )
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return np.ascontiguousarray(image)


def declared_size(data: bytes) -> tuple[int, int]:
    """(width, height) that a PNG's IHDR or a JPEG's frame header (SOF) declares.

    Read without decoding, so that the cost of an image is known before paying it.
    Raises BadImage when the size cannot be read, or is 0: such an image must not be
    decoded, since the decoder would find a size of its own, unchecked.
    """
    if not data:
        raise BadImage("the image is empty (0 bytes)")
    if data.startswith(_PNG):
        width, height = _png_size(data)
    elif data.startswith(_JPEG):
        width, height = _jpeg_size(data)
    else:
        raise BadImage("the data is neither PNG nor JPEG (unrecognised file signature)")
    if width == 0 or height == 0:
        raise BadImage(
            f"the image declares {width}x{height} px; width and height must be at least 1"
        )
    return width, height


def _png_size(data: bytes) -> tuple[int, int]:
    """Width and height from the IHDR chunk, which the PNG standard puts first."""
    if len(data) < _PNG_HEADER_END:
        raise BadImage(
            f"the PNG is truncated before its header: {len(data)} bytes, "
            f"its IHDR chunk ends at byte {_PNG_HEADER_END}"
        )
    length = int.from_bytes(data[8:12], "big")
    kind = data[12:16]
    if kind != b"IHDR":
        raise BadImage(
            f"the PNG is corrupt: its first chunk is {kind!r}, not IHDR, so its size "
            f"cannot be read; {_REEXPORT}"
        )
    if length != _PNG_IHDR_LENGTH:
        raise BadImage(
            f"the PNG is corrupt: its IHDR chunk is {length} bytes, the standard's is "
            f"{_PNG_IHDR_LENGTH}; {_REEXPORT}"
        )
    width = int.from_bytes(data[16:20], "big")
    height = int.from_bytes(data[20:24], "big")
    if width > _PNG_MAX_UINT or height > _PNG_MAX_UINT:
        raise BadImage(
            f"the PNG declares {width}x{height} px; the PNG standard allows at most "
            f"{_PNG_MAX_UINT} px a side"
        )
    return width, height


def _jpeg_size(data: bytes) -> tuple[int, int]:
    """Width and height from the first frame header (SOF), walking the marker segments.

    The walk follows ITU T.81 B.1.1.2 as libjpeg does: any number of 0xFF fill bytes
    before a marker, standalone markers without a length, every other segment skipped
    by its length. libjpeg uses the first SOF and refuses a second, so the first is the
    size it will allocate. What the standard does not allow is refused rather than
    guessed at, since a guess that differs from the decoder's is how the bomb got in.
    """
    end = len(data)
    i = 2  # after SOI
    for _ in range(MAX_JPEG_SEGMENTS):
        if i >= end:
            raise BadImage(
                f"the JPEG is truncated: it ends at byte {end} before its frame header "
                f"(SOF marker), so its size cannot be read"
            )
        if data[i] != 0xFF:
            raise BadImage(
                f"the JPEG is corrupt: byte {i} is 0x{data[i]:02X} where a marker (0xFF) "
                f"must be; {_REEXPORT}"
            )
        at = i
        fill = _FILL.match(data, i)
        i = fill.end() if fill is not None else i + 1
        if i >= end:
            raise BadImage(f"the JPEG is truncated: it ends in the fill bytes at byte {at}")
        marker = data[i]
        i += 1
        if marker in _STANDALONE:
            continue
        if marker == 0x00:
            raise BadImage(f"the JPEG is corrupt: 0xFF00 at byte {at} is not a marker; {_REEXPORT}")
        if marker == _EOI:
            raise BadImage(
                f"the JPEG is corrupt: it ends (EOI marker at byte {at}) before any frame "
                f"header (SOF), so its size cannot be read"
            )
        if marker == _SOS:
            raise BadImage(
                f"the JPEG is corrupt: its image data (SOS marker at byte {at}) comes before "
                f"any frame header (SOF), so its size cannot be read"
            )
        if i + 2 > end:
            raise BadImage(
                f"the JPEG is truncated: it ends inside the length of marker 0x{marker:02X} "
                f"at byte {at}"
            )
        length = int.from_bytes(data[i : i + 2], "big")
        if length < 2:
            raise BadImage(
                f"the JPEG is corrupt: marker 0x{marker:02X} at byte {at} has length "
                f"{length}, less than the 2 bytes of the length itself; {_REEXPORT}"
            )
        if i + length > end:
            raise BadImage(
                f"the JPEG is truncated: marker 0x{marker:02X} at byte {at} claims "
                f"{length} bytes, but only {end - i} remain"
            )
        if marker in _SOF:
            if length < _SOF_MIN_LENGTH:
                raise BadImage(
                    f"the JPEG is corrupt: its frame header (SOF) at byte {at} is {length} "
                    f"bytes, too short to hold a size"
                )
            height = int.from_bytes(data[i + 3 : i + 5], "big")
            width = int.from_bytes(data[i + 5 : i + 7], "big")
            return width, height
        i += length
    raise BadImage(
        f"the JPEG has more than {MAX_JPEG_SEGMENTS} marker segments before its frame "
        f"header (SOF); {_REEXPORT}"
    )


def _check_structure(data: bytes) -> None:
    """Refuse what would make the decoder allocate or work beyond the declared size."""
    if data.startswith(_PNG):
        _check_png_chunks(data)
        return
    scans = data.count(b"\xff\xda")  # every SOS marker; fill bytes keep FF before DA
    if scans > MAX_JPEG_SCANS:
        raise BadImage(
            f"the JPEG has {scans} scans; the limit is {MAX_JPEG_SCANS}, so {_REEXPORT} "
            f"(baseline, or progressive with a standard scan script)"
        )


def _check_png_chunks(data: bytes) -> None:
    """Every chunk up to IEND must lie within the data, and there must be few enough.

    OpenCV allocates (and zero-fills) a chunk's claimed length before reading it, so one
    57-byte PNG whose tEXt chunk claims 4 GiB costs 4 GiB; a chunk that fits in the data
    costs at most MAX_IMAGE_BYTES.
    """
    end = len(data)
    i = len(_PNG)
    for _ in range(MAX_PNG_CHUNKS):
        if i + 8 > end:
            raise BadImage(f"the PNG is truncated: it ends at byte {end} without an IEND chunk")
        length = int.from_bytes(data[i : i + 4], "big")
        kind = data[i + 4 : i + 8]
        if length > _PNG_MAX_UINT or i + 12 + length > end:
            raise BadImage(
                f"the PNG is truncated or corrupt: chunk {kind!r} at byte {i} claims "
                f"{length} bytes, but only {max(end - i - 12, 0)} remain"
            )
        if kind == b"IEND":
            return
        i += 12 + length
    raise BadImage(f"the PNG has more than {MAX_PNG_CHUNKS} chunks; {_REEXPORT}")
