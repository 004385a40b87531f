"""Frames as real cameras send them: padded MJPEG buffers, bytes after a PNG, big APP segments.

OpenCV and ``compressed_image_transport`` decode all of these; so must the shared decoder.
"""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from clip_state_recognition.bags.image_encode import encode_compressed_fields
from clip_state_recognition.core.image_decode import ImageFieldError, decode_compressed_image


def photo(height: int = 48, width: int = 64) -> np.ndarray:
    """A smooth colour image (JPEG keeps it within a few levels)."""
    rows, columns = np.mgrid[0:height, 0:width]
    image = np.stack([200 - rows, columns * 3, rows * 2 + 40], axis=2)
    return image.clip(0, 255).astype(np.uint8)


def payload(image_format: str) -> bytes:
    return encode_compressed_fields(photo(), image_format, quality=95)["data"]


def decode(data: bytes, image_format: str = "jpeg") -> np.ndarray:
    return decode_compressed_image(SimpleNamespace(format=image_format, data=data),
                                   source="/camera/image_raw/compressed")


@pytest.mark.parametrize("padding", [1, 15, 16, 17, 4096, 100_000])
def test_zero_padded_mjpeg_buffers_decode_like_the_plain_jpeg(padding):
    plain = decode(payload("jpeg"))
    np.testing.assert_array_equal(decode(payload("jpeg") + bytes(padding)), plain)


def test_jpeg_followed_by_non_zero_bytes_decodes():
    trailing = np.random.default_rng(1).integers(1, 256, 300, dtype=np.uint8).tobytes()
    np.testing.assert_array_equal(decode(payload("jpeg") + trailing), decode(payload("jpeg")))


@pytest.mark.parametrize("trailing", [b"\x00", b"\x00" * 64, b"garbage after IEND" * 10])
def test_png_with_bytes_after_iend_decodes_exactly(trailing):
    np.testing.assert_array_equal(decode(payload("png") + trailing, "png"), photo())


def app_segment(marker: int, body_size: int) -> bytes:
    """One APPn segment (e.g. APP2 holding an ICC profile) with a ``body_size``-byte body."""
    return bytes([0xFF, marker]) + (body_size + 2).to_bytes(2, "big") + b"\x5a" * body_size


def test_jpeg_with_more_than_64_kb_of_app_segments_before_the_frame_header_decodes():
    data = payload("jpeg")
    # Three maximal APP2 segments (a large ICC profile) and an APP1 (EXIF) right after SOI:
    # the start-of-frame marker then lies about 200 KB into the file.
    big = app_segment(0xE2, 65533) * 3 + app_segment(0xE1, 4000)
    with_icc = data[:2] + big + data[2:]
    assert with_icc.index(b"\xff\xc0") > 3 * 65536
    np.testing.assert_array_equal(decode(with_icc), decode(data))


def test_truncated_jpeg_is_still_reported_even_when_zero_padded():
    data = payload("jpeg")
    cut = data[:len(data) // 2] + bytes(64)
    with pytest.raises(ImageFieldError, match="truncated") as caught:
        decode(cut)
    assert caught.value.field == "data" and caught.value.fault == "truncated"


def test_jpeg_cut_inside_its_headers_is_reported_as_truncated():
    data = payload("jpeg")
    with pytest.raises(ImageFieldError, match="truncated"):
        decode(data[:data.index(b"\xff\xda")])


def test_png_cut_before_iend_is_reported_as_truncated():
    data = payload("png")
    with pytest.raises(ImageFieldError, match="IEND"):
        decode(data[:data.rindex(b"IEND") - 4] + bytes(32), "png")


def test_decoding_does_not_need_imread_color_rgb(monkeypatch):
    """OpenCV 4.6 (Ubuntu 24.04's python3-opencv) has no IMREAD_COLOR_RGB."""
    monkeypatch.delattr(cv2, "IMREAD_COLOR_RGB", raising=False)
    assert np.abs(decode(payload("jpeg")).astype(int) - photo()).max() <= 8
    np.testing.assert_array_equal(decode(payload("png"), "png"), photo())
