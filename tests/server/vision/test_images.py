import struct
import zlib

import cv2
import numpy as np
import pytest

from server.vision import images
from server.vision.images import decode_image
from shared.errors import BadImage


def png_bytes(array):
    ok, data = cv2.imencode(".png", array)
    assert ok
    return data.tobytes()


def test_decodes_png_and_jpeg():
    image = np.zeros((30, 40, 3), np.uint8)
    image[10:20, 10:30] = (10, 200, 30)
    assert decode_image(png_bytes(image)).shape == (30, 40, 3)
    _, jpg = cv2.imencode(".jpg", image, [cv2.IMWRITE_JPEG_QUALITY, 85])
    assert decode_image(jpg.tobytes()).shape == (30, 40, 3)


def test_gray_sixteen_bit_and_alpha_are_normalised():
    gray = np.full((8, 9), 40000, np.uint16)
    out = decode_image(png_bytes(gray))
    assert out.dtype == np.uint8 and out.shape == (8, 9) and out[0, 0] == 40000 // 257
    bgra = np.zeros((5, 6, 4), np.uint8)
    assert decode_image(png_bytes(bgra)).shape == (5, 6, 3)


def huge_png_header(width, height):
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
def test_bad_images(data, match):
    with pytest.raises(BadImage, match=match):
        decode_image(data)


def test_oversized_payload(monkeypatch):
    monkeypatch.setattr(images, "MAX_IMAGE_BYTES", 100)
    with pytest.raises(BadImage, match="limit"):
        decode_image(png_bytes(np.zeros((50, 50), np.uint8)))


def test_jpeg_declared_size_is_read_before_decoding():
    ok, jpg = cv2.imencode(".jpg", np.zeros((30, 40, 3), np.uint8))
    assert ok
    assert images._declared_size(jpg.tobytes()) == (40, 30)
