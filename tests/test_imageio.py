"""Header probing and guarded decoding: every bad file gets a clear error, never a crash."""

import struct
import zlib

import cv2
import numpy as np
import pytest

from pipeline.imageio import ImageError, check_header, decode_gray, probe_file, reduction_factor
from tests.conftest import jpeg_bytes


def png_header_only(w: int, h: int) -> bytes:
    """A PNG whose IHDR declares w x h (no real pixel data)."""

    def chunk(kind, data):
        return (
            struct.pack(">I", len(data))
            + kind
            + data
            + struct.pack(">I", zlib.crc32(kind + data) & 0xFFFFFFFF)
        )

    ihdr = struct.pack(">IIBBBBB", w, h, 8, 0, 0, 0, 0)
    return (
        b"\x89PNG\r\n\x1a\n"
        + chunk(b"IHDR", ihdr)
        + chunk(b"IDAT", zlib.compress(b"\0" * 10))
        + chunk(b"IEND", b"")
    )


def jpeg_with_declared_size(w: int, h: int) -> bytes:
    data = bytearray(jpeg_bytes())
    sof = data.index(b"\xff\xc0")
    data[sof + 5 : sof + 9] = struct.pack(">HH", h, w)
    return bytes(data)


def test_valid_jpeg_and_png_headers():
    assert check_header(jpeg_bytes(64, 48)) == (64, 48, "JPEG")
    png = cv2.imencode(".png", np.zeros((30, 40), np.uint8))[1].tobytes()
    assert check_header(png) == (40, 30, "PNG")


@pytest.mark.parametrize(
    "data, message",
    [
        (b"", "empty file"),
        (b"<html><body>404 Not Found</body></html>", "not an image"),
        (jpeg_bytes(200, 150)[:4000], "truncated JPEG"),
        (cv2.imencode(".png", np.zeros((30, 40), np.uint8))[1].tobytes()[:-12], "truncated PNG"),
        (
            cv2.imencode(".bmp", np.zeros((30, 40), np.uint8))[1].tobytes(),
            "unsupported image format",
        ),
        (jpeg_with_declared_size(30000, 30000), "too large"),
        (png_header_only(30000, 30000), "too large"),
    ],
)
def test_bad_headers_have_clear_errors(data, message):
    with pytest.raises(ImageError, match=message):
        check_header(data)


def test_pixel_limit_is_configurable():
    with pytest.raises(ImageError, match="limit 0 MP"):
        check_header(jpeg_bytes(64, 48), max_pixels=1000)


def test_probe_records_errors_instead_of_raising(tmp_path):
    p = tmp_path / "x.jpg"
    p.write_bytes(b"")
    head = probe_file(str(p))
    assert head.error == "empty file (0 bytes)" and head.width is None
    missing = probe_file(str(tmp_path / "missing.jpg"))
    assert missing.error.startswith("cannot read file")
    p.write_bytes(jpeg_bytes(64, 48))
    good = probe_file(str(p))
    assert (good.width, good.height, good.format, good.error) == (64, 48, "JPEG", None)
    assert len(good.sha1) == 40 and good.nbytes == p.stat().st_size


def test_decode_at_fixed_working_resolution():
    img = np.random.default_rng(0).integers(0, 255, (720, 800), dtype=np.uint8)
    data = cv2.imencode(".jpg", img)[1].tobytes()
    assert reduction_factor(800, 720, 400) == 2
    assert decode_gray(data, 400).shape == (360, 400)  # DCT-reduced, no resize
    assert decode_gray(data, 300).shape == (270, 300)  # reduced, then area resize
    small = cv2.imencode(".jpg", img[:200, :300])[1].tobytes()
    assert decode_gray(small, 400).shape == (200, 300)  # never upscaled


def test_decode_refuses_bombs_before_allocating():
    with pytest.raises(ImageError, match="too large"):
        decode_gray(jpeg_with_declared_size(30000, 30000), 400)
