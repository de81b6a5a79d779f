"""Decoding of uploaded or captured images, with limits that keep a hostile input small."""

from __future__ import annotations

import cv2
import numpy as np
import numpy.typing as npt

from shared.errors import BadImage

MAX_IMAGE_BYTES = 32 * 1024 * 1024
MAX_IMAGE_PIXELS = 4096 * 4096

_PNG = b"\x89PNG\r\n\x1a\n"
_JPEG = b"\xff\xd8\xff"


def decode_image(data: bytes) -> npt.NDArray[np.uint8]:
    """Decode PNG or JPEG bytes to a BGR (or gray) uint8 array.

    The header is checked before decoding, so that a huge or non-image payload is
    refused without allocating its pixels.
    """
    if not data:
        raise BadImage("the image is empty (0 bytes)")
    if len(data) > MAX_IMAGE_BYTES:
        raise BadImage(f"the image is {len(data)} bytes; the limit is {MAX_IMAGE_BYTES}")
    if not (data.startswith(_PNG) or data.startswith(_JPEG)):
        raise BadImage("the data is neither PNG nor JPEG (unrecognised file signature)")
    width, height = _declared_size(data)
    if width * height > MAX_IMAGE_PIXELS:
        raise BadImage(
            f"the image declares {width}x{height} px; the limit is {MAX_IMAGE_PIXELS} pixels"
        )
    image = cv2.imdecode(np.frombuffer(data, np.uint8), cv2.IMREAD_UNCHANGED)
    if image is None or image.size == 0:
        raise BadImage("the image is corrupt: it could not be decoded")
    if image.dtype != np.uint8:
        image = (
            (image / 257).astype(np.uint8) if image.dtype == np.uint16 else image.astype(np.uint8)
        )
    if image.ndim == 3 and image.shape[2] == 4:
        image = cv2.cvtColor(image, cv2.COLOR_BGRA2BGR)
    return np.ascontiguousarray(image)


def _declared_size(data: bytes) -> tuple[int, int]:
    """Width and height from a PNG IHDR or a JPEG SOF marker, (0, 0) if not found."""
    if data.startswith(_PNG):
        if len(data) < 24:
            raise BadImage("the PNG is truncated before its header")
        return int.from_bytes(data[16:20], "big"), int.from_bytes(data[20:24], "big")
    i = 2
    while i + 9 < len(data):
        if data[i] != 0xFF:
            i += 1
            continue
        marker = data[i + 1]
        if 0xC0 <= marker <= 0xCF and marker not in (0xC4, 0xC8, 0xCC):
            return int.from_bytes(data[i + 7 : i + 9], "big"), int.from_bytes(
                data[i + 5 : i + 7], "big"
            )
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            i += 2
            continue
        i += 2 + int.from_bytes(data[i + 2 : i + 4], "big")
    return 0, 0
