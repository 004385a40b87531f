"""The one image decoder: every encoding a camera publishes, row padding, and bad input."""

from __future__ import annotations

import array
import struct
from types import SimpleNamespace

import numpy as np
import pytest

from clip_state_recognition.bags.image_encode import encode_compressed_fields, encode_image_fields
from clip_state_recognition.core.image_decode import (
    MAX_SIDE,
    SUPPORTED_ENCODINGS,
    decode_compressed_image,
    decode_image_message,
    decode_raw_image,
    read_serialized_image,
)
from clip_state_recognition.errors import ImageDecodeError, ImageFieldError

EXACT_ENCODINGS = ("rgb8", "bgr8", "rgba8", "bgra8", "rgb16", "bgr16", "rgba16", "bgra16")


def random_image(height: int = 6, width: int = 8, seed: int = 0) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, 256, (height, width, 3), dtype=np.uint8)


def smooth_image(height: int = 32, width: int = 32) -> np.ndarray:
    """A slowly varying colour image (chroma subsampling and demosaicing keep it)."""
    image = np.zeros((height, width, 3), np.uint8)
    image[..., 0] = 200
    image[..., 1] = (np.arange(width) * 4)[None, :]
    image[..., 2] = (np.arange(height) * 3 + 20)[:, None]
    return image


def as_message(fields: dict) -> SimpleNamespace:
    return SimpleNamespace(**fields)


@pytest.mark.parametrize("encoding", EXACT_ENCODINGS)
@pytest.mark.parametrize("padding", [0, 6])
@pytest.mark.parametrize("big_endian", [False, True])
def test_colour_encodings_round_trip_exactly_with_row_padding(encoding, padding, big_endian):
    image = random_image()
    fields = encode_image_fields(image, encoding, row_padding=padding, big_endian=big_endian)
    assert fields["step"] > fields["width"] * 3 or padding == 0
    decoded = decode_raw_image(as_message(fields))
    assert decoded.shape == (6, 8, 3) and decoded.dtype == np.uint8
    np.testing.assert_array_equal(decoded, image)


@pytest.mark.parametrize("encoding", ["mono8", "mono16"])
def test_mono_images_become_grey_rgb(encoding):
    image = smooth_image()
    decoded = decode_raw_image(as_message(encode_image_fields(image, encoding,
                                                              row_padding=2)))
    assert decoded.shape == (32, 32, 3)
    np.testing.assert_array_equal(decoded[..., 0], decoded[..., 1])
    np.testing.assert_array_equal(decoded[..., 1], decoded[..., 2])
    expected_grey = image.astype(float) @ np.array([0.299, 0.587, 0.114])
    assert np.abs(decoded[..., 0] - expected_grey).max() <= 1.0


def test_mono16_rounds_to_eight_bits_as_cv_bridge_and_honours_big_endian():
    # round(v * 255 / 65535): 0x01FF -> 1.99 -> 2 (dropping the low byte would give 1).
    values = np.array([[0x0000, 0x01FF, 0x8000, 0xFFFF]], dtype=np.uint16)
    for big_endian in (False, True):
        data = values.astype(">u2" if big_endian else "<u2").tobytes()
        message = SimpleNamespace(encoding="mono16", height=1, width=4, step=8,
                                  is_bigendian=int(big_endian), data=data)
        np.testing.assert_array_equal(decode_raw_image(message)[0, :, 0], [0, 2, 0x80, 0xFF])


@pytest.mark.parametrize("encoding", ["yuv422", "uyvy", "yuv422_yuy2", "yuyv"])
def test_yuv422_decodes_to_the_original_colours(encoding):
    image = smooth_image()
    decoded = decode_raw_image(as_message(encode_image_fields(image, encoding,
                                                              row_padding=4)))
    assert np.abs(decoded.astype(int) - image).max() <= 4


def test_yuv422_is_uyvy_and_yuv422_yuy2_is_yuyv_as_in_sensor_msgs():
    # One pure red pixel pair: Y=81, U=90, V=240 (BT.601 limited range).
    uyvy = SimpleNamespace(encoding="yuv422", height=1, width=2, step=4,
                           data=bytes([90, 81, 240, 81]))
    yuyv = SimpleNamespace(encoding="yuv422_yuy2", height=1, width=2, step=4,
                           data=bytes([81, 90, 81, 240]))
    for message in (uyvy, yuyv):
        red, green, blue = decode_raw_image(message)[0, 0].astype(int)
        assert red > 240 and green < 15 and blue < 15


@pytest.mark.parametrize("encoding", ["bayer_rggb8", "bayer_bggr8", "bayer_gbrg8",
                                      "bayer_grbg8", "bayer_rggb16", "bayer_bggr16",
                                      "bayer_gbrg16", "bayer_grbg16"])
def test_bayer_patterns_demosaic_to_the_right_colours(encoding):
    image = smooth_image()
    decoded = decode_raw_image(as_message(encode_image_fields(image, encoding)))
    assert np.abs(decoded.astype(int) - image)[2:-2, 2:-2].max() <= 4


def test_every_supported_encoding_decodes():
    image = smooth_image()
    for encoding in SUPPORTED_ENCODINGS:
        decoded = decode_image_message(as_message(encode_image_fields(image, encoding)))
        assert decoded.shape == image.shape and decoded.dtype == np.uint8, encoding


def test_rclpy_style_array_data_and_rosbags_style_numpy_data_both_work():
    image = random_image()
    fields = encode_image_fields(image, "bgr8")
    for data in (array.array("B", fields["data"]), np.frombuffer(fields["data"], np.uint8),
                 list(fields["data"])):
        decoded = decode_raw_image(as_message({**fields, "data": data}))
        np.testing.assert_array_equal(decoded, image)


@pytest.mark.parametrize("image_format", ["jpeg", "png"])
def test_compressed_images_decode_to_rgb(image_format):
    image = smooth_image()
    fields = encode_compressed_fields(image, image_format, quality=95)
    decoded = decode_image_message(as_message(fields))
    assert decoded.shape == image.shape
    assert np.abs(decoded.astype(int) - image).max() <= (0 if image_format == "png" else 8)


def test_compressed_rgb8_format_swaps_channels_back():
    image = smooth_image()
    fields = encode_compressed_fields(image[:, :, ::-1].copy(), "png")
    fields["format"] = "rgb8; png compressed rgb8"
    np.testing.assert_array_equal(decode_compressed_image(as_message(fields)), image)


def raw(**overrides) -> SimpleNamespace:
    fields = encode_image_fields(random_image(), "rgb8")
    fields.update(overrides)
    return SimpleNamespace(**fields)


@pytest.mark.parametrize(("message", "field", "words"), [
    (raw(encoding="32FC1"), "encoding", "not supported"),
    (raw(encoding="rgb9"), "encoding", "rgb8"),
    (raw(height=0, data=b"", step=24), "height", "empty"),
    (raw(width=0), "width", "empty"),
    (raw(width=MAX_SIDE + 1), "width", "more than"),
    (raw(height=-3), "height", "empty"),
    (raw(step=10), "step", "shorter than one row"),
    (raw(step=30), "data", "step * height"),
    (raw(data=b"\x00" * 10), "data", "step * height"),
    (raw(data="not bytes"), "data", "byte sequence"),
    (raw(height="6"), "height", "integer"),
    (raw(encoding="yuv422", width=3, step=6, data=b"\x00" * 36), "width", "even"),
    (SimpleNamespace(encoding="rgb8", height=2, width=2, step=6), "data", "missing"),
])
def test_malformed_raw_images_name_the_faulty_field(message, field, words):
    with pytest.raises(ImageFieldError) as caught:
        decode_raw_image(message, source="/head_camera/rgb/image_raw")
    assert caught.value.field == field
    text = str(caught.value)
    assert text.startswith("/head_camera/rgb/image_raw: ") and words in text


def test_absurd_total_size_is_rejected_before_allocating():
    message = raw(height=MAX_SIDE, width=MAX_SIDE, step=MAX_SIDE * 3)
    with pytest.raises(ImageFieldError, match="more than"):
        decode_raw_image(message)


def compressed(image_format: str = "jpeg") -> dict:
    return encode_compressed_fields(smooth_image(64, 48), image_format)


@pytest.mark.parametrize(("fields", "words"), [
    ({"format": "jpeg", "data": b""}, "empty"),
    ({"format": "jpeg", "data": b"GIF89a" + b"\x00" * 40}, "neither JPEG nor PNG"),
    ({**compressed(), "data": compressed()["data"][:200]}, "truncated"),
    ({**compressed("png"), "data": compressed("png")["data"][:-20]}, "truncated"),
    ({"format": "png", "data": compressed("png")["data"][:30]}, "truncated"),
    ({"format": "16UC1; compressedDepth", "data": compressed("png")["data"]}, "depth"),
    ({"format": "jpeg", "data": b"\xff\xd8\xff\xd9"}, "corrupt"),
])
def test_malformed_compressed_images_are_reported(fields, words):
    with pytest.raises(ImageDecodeError, match=words):
        decode_compressed_image(SimpleNamespace(**fields), source="/camera/compressed")


def test_jpeg_header_claiming_an_absurd_size_is_rejected_without_decoding():
    data = bytearray(compressed()["data"])
    start = data.index(b"\xff\xc0")
    data[start + 5:start + 9] = (60000).to_bytes(2, "big") + (60000).to_bytes(2, "big")
    with pytest.raises(ImageFieldError, match="more than"):
        decode_compressed_image(SimpleNamespace(format="jpeg", data=bytes(data)))


def test_corrupt_jpeg_body_is_an_error_or_a_full_size_image():
    data = bytearray(compressed()["data"])
    rng = np.random.default_rng(3)
    for trial in range(20):
        damaged = bytearray(data)
        for index in rng.integers(2, len(data) - 2, size=8):
            damaged[index] = int(rng.integers(0, 256))
        try:
            decoded = decode_compressed_image(SimpleNamespace(format="jpeg",
                                                              data=bytes(damaged)))
        except ImageDecodeError:
            continue
        assert decoded.shape == (64, 48, 3), trial


def test_fuzzed_messages_raise_only_image_decode_errors():
    """Thousands of random messages: each decodes to HxWx3 uint8 or raises the one error."""
    rng = np.random.default_rng(7)
    good_raw = encode_image_fields(random_image(4, 6), "rgb8")
    good_jpeg = compressed()["data"]
    encodings = list(SUPPORTED_ENCODINGS) + ["", "RGB8", "32FC1", "16UC1", "bayer_xxxx8"]
    outcomes = {"decoded": 0, "rejected": 0}
    for _ in range(3000):
        if rng.random() < 0.5:
            data = bytearray(good_raw["data"])
            if rng.random() < 0.5:
                data = data[:int(rng.integers(0, len(data) + 1))]
            elif rng.random() < 0.5:
                data += bytes(int(rng.integers(1, 40)))
            message = SimpleNamespace(
                encoding=str(rng.choice(encodings)),
                height=int(rng.choice([0, 1, 4, 5, -1, 70000, 2**31])),
                width=int(rng.choice([0, 2, 6, 7, 3, 2**20])),
                step=int(rng.choice([0, 6, 12, 18, 24, 30, 1])),
                is_bigendian=int(rng.integers(0, 2)), data=bytes(data))
        else:
            data = bytearray(good_jpeg)
            choice = rng.random()
            if choice < 0.3:
                data = data[:int(rng.integers(0, len(data)))]
            elif choice < 0.7:
                for index in rng.integers(0, len(data), size=int(rng.integers(1, 20))):
                    data[index] = int(rng.integers(0, 256))
            else:
                data = bytearray(rng.integers(0, 256, int(rng.integers(0, 300)),
                                              dtype=np.uint8).tobytes())
            message = SimpleNamespace(format=str(rng.choice(["jpeg", "png", "", "x"])),
                                      data=bytes(data))
        try:
            decoded = decode_image_message(message)
        except ImageDecodeError:
            outcomes["rejected"] += 1
            continue
        assert decoded.ndim == 3 and decoded.shape[2] == 3 and decoded.dtype == np.uint8
        outcomes["decoded"] += 1
    assert outcomes["rejected"] > 1000 and outcomes["decoded"] > 0


def test_encoders_reject_what_they_cannot_write():
    with pytest.raises(ImageDecodeError, match="HxWx3"):
        encode_image_fields(np.zeros((4, 4), np.uint8), "rgb8")
    with pytest.raises(ImageDecodeError, match="cannot encode"):
        encode_image_fields(random_image(), "32FC1")
    with pytest.raises(ImageDecodeError, match="jpeg or png"):
        encode_compressed_fields(random_image(), "webp")


def cdr_image(order: str, *, frame_id: str = "cam", encoding: str = "rgb8", height: int = 2,
              width: int = 3, step: int = 9, data: bytes = bytes(range(18)),
              big_endian: int = 0) -> bytes:
    """A ``sensor_msgs/Image`` in CDR, written here field by field (``order`` ``<`` or ``>``)."""
    body = bytearray()

    def align() -> None:
        body.extend(b"\0" * (-len(body) % 4))

    def string(text: str) -> None:
        align()
        raw = text.encode() + b"\0"
        body.extend(struct.pack(order + "I", len(raw)) + raw)

    body.extend(struct.pack(order + "iI", -3, 123456789))
    string(frame_id)
    align()
    body.extend(struct.pack(order + "II", height, width))
    string(encoding)
    body.append(big_endian)
    align()
    body.extend(struct.pack(order + "II", step, len(data)) + data)
    body.extend(b"\0" * (-len(body) % 4))
    return (b"\0\1" if order == "<" else b"\0\0") + b"\0\0" + bytes(body)


@pytest.mark.parametrize("order", ["<", ">"])
@pytest.mark.parametrize("frame_id", ["", "c", "cam", "head_camera_rgb_optical_frame", "kämera"])
def test_a_serialized_image_is_read_in_place_in_either_byte_order(order: str, frame_id: str):
    raw = cdr_image(order, frame_id=frame_id, big_endian=1)
    image = read_serialized_image(raw, lambda sec, nanosec, frame: (sec, nanosec, frame))
    assert image is not None
    assert image.header == (-3, 123456789, frame_id)
    assert (image.height, image.width, image.encoding, image.step, image.is_bigendian) == (
        2, 3, "rgb8", 9, 1)
    assert bytes(image.data) == bytes(range(18))
    assert np.shares_memory(np.frombuffer(image.data, np.uint8), np.frombuffer(raw, np.uint8))
    np.testing.assert_array_equal(decode_raw_image(image),
                                  np.arange(18, dtype=np.uint8).reshape(2, 3, 3))


@pytest.mark.parametrize("raw", [
    b"", b"\0\1\0\0", b"\1\0\0\0" + cdr_image("<")[4:], cdr_image("<")[:-8],
    cdr_image("<") + b"\0" * 4, cdr_image("<", data=b"")[:30]])
def test_bytes_that_are_not_a_serialized_image_read_as_none(raw: bytes):
    assert read_serialized_image(raw, lambda *header: header) is None
