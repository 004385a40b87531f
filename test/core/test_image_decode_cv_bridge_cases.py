"""The cases of cv_bridge's own tests, as cases for the shared decoder.

Ported from ros-perception/vision_opencv ``cv_bridge/test/`` (``conversions.py``,
``utest.cpp``, ``utest2.cpp``, ``test_endian.cpp``, ``test_compression.cpp``): the same
inputs and expected values, asked of :mod:`clip_state_recognition.core.image_decode`, whose
only output is 8-bit RGB. Cases about encodings the decoder does not accept (``32SC2``,
``32FC1``, ``nv12``) become "refused, naming the field" cases.
"""

from __future__ import annotations

from types import SimpleNamespace

import cv2
import numpy as np
import pytest

from clip_state_recognition.bags.image_encode import encode_image_fields
from clip_state_recognition.core.image_decode import (
    ImageFieldError,
    decode_compressed_image,
    decode_image_message,
    decode_raw_image,
)

GRID_SIZES = [(100, 100), (100, 700), (400, 300), (700, 100), (700, 700)]
"""(height, width) from conversions.py's 100..700 grid (a spread of it, not all 49)."""


def random_pixels(shape: tuple[int, ...], *, high: int = 256, dtype=np.uint8,
                  seed: int = 77) -> np.ndarray:
    return np.random.default_rng(seed).integers(0, high, shape).astype(dtype)


def png_message(pixels: np.ndarray, image_format: str = "png") -> SimpleNamespace:
    ok, buffer = cv2.imencode(".png", pixels)
    assert ok
    return SimpleNamespace(format=image_format, data=buffer.tobytes())


def jpeg_message(pixels: np.ndarray) -> SimpleNamespace:
    ok, buffer = cv2.imencode(".jpg", pixels, [cv2.IMWRITE_JPEG_QUALITY, 90])
    assert ok
    return SimpleNamespace(format="jpeg", data=buffer.tobytes())


def cv_bridge_scale(values: np.ndarray) -> np.ndarray:
    """cv_bridge's 16 -> 8 bit rule, ``convertTo(CV_8U, 255.0 / 65535.0)``, in floats."""
    return np.rint(values.astype(np.float64) * 255.0 / 65535.0).astype(np.uint8)


# --- conversions.py -----------------------------------------------------------------------

@pytest.mark.parametrize(("height", "width"), GRID_SIZES)
@pytest.mark.parametrize("encoding", ["mono8", "rgb8", "rgba8", "bgr8", "mono16", "rgb16"])
def test_encode_decode_keeps_the_size_of_every_grid_image(height, width, encoding):
    image = random_pixels((height, width, 3))
    decoded = decode_raw_image(SimpleNamespace(**encode_image_fields(image, encoding)))
    assert decoded.shape == (height, width, 3) and decoded.dtype == np.uint8
    if encoding in ("rgb8", "rgba8", "bgr8", "rgb16"):
        np.testing.assert_array_equal(decoded, image)


@pytest.mark.parametrize(("height", "width"), GRID_SIZES)
@pytest.mark.parametrize("channels", [None, 1, 3])
@pytest.mark.parametrize("codec", ["jpeg", "png"])
def test_compressed_grey_and_colour_images_keep_their_size(height, width, channels, codec):
    shape = (height, width) if channels is None else (height, width, channels)
    pixels = random_pixels(shape)
    message = jpeg_message(pixels) if codec == "jpeg" else png_message(pixels)
    decoded = decode_compressed_image(message)
    assert decoded.shape == (height, width, 3) and decoded.dtype == np.uint8
    if codec == "png":
        grey = pixels.reshape(height, width, -1)
        expected = np.repeat(grey, 3, axis=2) if grey.shape[2] == 1 else grey[:, :, ::-1]
        np.testing.assert_array_equal(decoded, expected)


def test_big_endian_samples_decode_like_little_endian_ones():
    image = random_pixels((30, 40, 3))
    for encoding in ("rgb16", "bgra16", "mono16", "bayer_rggb16"):
        little = decode_raw_image(SimpleNamespace(**encode_image_fields(image, encoding)))
        big_fields = encode_image_fields(image, encoding, big_endian=True)
        assert big_fields["is_bigendian"] == 1
        np.testing.assert_array_equal(decode_raw_image(SimpleNamespace(**big_fields)), little)


# --- test_endian.cpp ----------------------------------------------------------------------

def test_big_endian_values_are_read_in_the_message_byte_order():
    # 1 and 2 written big-endian (opposite to the host) must read back as 1 and 2: here as
    # 16-bit grey samples 257 and 65535 (cv_bridge's 32SC2 is not a camera encoding).
    data = np.array([257, 65535], dtype=">u2").tobytes()
    message = SimpleNamespace(encoding="mono16", height=1, width=2, step=4, is_bigendian=1,
                              data=data)
    np.testing.assert_array_equal(decode_raw_image(message)[0, :, 0], [1, 255])


def test_an_encoding_cv_bridge_has_but_cameras_do_not_is_refused_by_name():
    message = SimpleNamespace(encoding="32SC2", height=1, width=1, step=8, is_bigendian=1,
                              data=bytes(8))
    with pytest.raises(ImageFieldError) as caught:
        decode_raw_image(message)
    assert caught.value.field == "encoding" and "32SC2" in str(caught.value)


# --- utest.cpp ----------------------------------------------------------------------------

def test_channel_order_mono16_to_colour_scales_as_cv_bridge():
    # ChannelOrder: mono16 filled with 1000 -> bgr8 of 1000 * 255 / 65535 = 3.89 -> 4.
    message = SimpleNamespace(encoding="mono16", height=200, width=200, step=400,
                              data=np.full((200, 200), 1000, "<u2").tobytes())
    decoded = decode_raw_image(message)
    assert decoded.shape == (200, 200, 3)
    assert (decoded == 4).all()


def test_an_image_message_without_data_is_refused():
    # initialization: a bgr8 200x200 message whose data was never filled.
    message = SimpleNamespace(encoding="bgr8", height=200, width=200, step=600, data=b"")
    with pytest.raises(ImageFieldError) as caught:
        decode_raw_image(message)
    assert caught.value.field == "data" and caught.value.fault == "size-mismatch"


@pytest.mark.parametrize("height", [100, 101, 200, 299, 300])
def test_rgb_images_of_many_ratios_decode(height):
    message = SimpleNamespace(encoding="rgb8", height=height, width=200, step=600,
                              data=bytes(height * 600))
    assert decode_raw_image(message).shape == (height, 200, 3)


def test_image_message_step_padded_short_and_exact():
    # imageMessageStep: mono8 220x200 with step 208 (padded), 199 (too short), 200 (exact).
    pixels = random_pixels((220, 200))
    padded = np.zeros((220, 208), np.uint8)
    padded[:, :200] = pixels
    decoded = decode_raw_image(SimpleNamespace(encoding="mono8", height=220, width=200,
                                               step=208, data=padded.tobytes()))
    assert decoded.shape == (220, 200, 3)
    np.testing.assert_array_equal(decoded[:, :, 0], pixels)
    with pytest.raises(ImageFieldError) as caught:
        decode_raw_image(SimpleNamespace(encoding="mono8", height=220, width=200, step=199,
                                         data=bytes(220 * 199)))
    assert caught.value.field == "step"
    exact = decode_raw_image(SimpleNamespace(encoding="mono8", height=220, width=200, step=200,
                                             data=pixels.tobytes()))
    np.testing.assert_array_equal(exact[:, :, 2], pixels)


def test_float_images_are_refused_naming_the_encoding():
    # imageMessageConversion converts 32FC1 / 32FC10; they carry no colour to recognise.
    for encoding, channels in (("32FC1", 1), ("32FC10", 10)):
        step = 200 * 4 * channels
        message = SimpleNamespace(encoding=encoding, height=220, width=200, step=step,
                                  data=bytes(220 * step))
        with pytest.raises(ImageFieldError, match=encoding):
            decode_raw_image(message)


# --- utest2.cpp ---------------------------------------------------------------------------

@pytest.mark.parametrize("encoding", ["rgb8", "rgba8", "rgb16", "rgba16", "bgr8", "bgra8",
                                      "bgr16", "bgra16", "mono8", "mono16", "uyvy", "yuv422",
                                      "yuyv", "yuv422_yuy2"])
def test_encode_decode_of_every_colour_mono_and_yuv_encoding(encoding):
    # testCase_encode_decode: 400x400, uniform random values in [0, 127), seed 77.
    image = random_pixels((400, 400, 3), high=127)
    decoded = decode_image_message(SimpleNamespace(**encode_image_fields(image, encoding)))
    assert decoded.shape == (400, 400, 3) and decoded.dtype == np.uint8
    if not encoding.startswith(("mono", "uyvy", "yuv", "yuyv")):
        assert np.abs(decoded.astype(int) - image).max() == 0


# --- test_compression.cpp -----------------------------------------------------------------

@pytest.mark.parametrize("stored", ["bgr8", "rgb8"])
def test_png_of_three_channels_round_trips_exactly(stored):
    rgb = random_pixels((10, 10, 3), seed=0)
    pixels = rgb[:, :, ::-1] if stored == "bgr8" else rgb
    message = png_message(np.ascontiguousarray(pixels), f"{stored}; png compressed {stored}")
    np.testing.assert_array_equal(decode_compressed_image(message), rgb)


def test_png_of_four_channels_keeps_the_colour_and_drops_alpha():
    bgra = random_pixels((10, 10, 4), seed=0)
    decoded = decode_compressed_image(png_message(bgra, "bgra8; png compressed bgra8"))
    np.testing.assert_array_equal(decoded, bgra[:, :, 2::-1])


def test_sixteen_bit_png_scales_to_eight_bits_as_cv_bridge():
    # compression16bit: 0, 2308 and 65535 among random 16-bit values.
    grey = random_pixels((10, 10), high=65536, dtype=np.uint16, seed=0)
    grey[0, 0], grey[0, 1], grey[0, 2] = 0, 2308, 65535
    decoded = decode_compressed_image(png_message(grey, "mono16; png compressed mono16"))
    np.testing.assert_array_equal(decoded[:, :, 0], cv_bridge_scale(grey))
    assert decoded[0, 2, 0] == 255 and decoded[0, 0, 0] == 0 and decoded[0, 1, 0] == 9


def test_sixteen_bit_grey_is_scaled_down_not_saturated():
    # compression16bitTo8bitFormat: 40000 -> 40000 * 255 / 65535 = 156.
    flat = np.full((8, 8), 40000, np.uint16)
    assert (decode_compressed_image(png_message(flat))[:, :, 0] == 156).all()
    raw = SimpleNamespace(encoding="mono16", height=8, width=8, step=16,
                          data=flat.astype("<u2").tobytes())
    assert (decode_raw_image(raw) == 156).all()


def test_sixteen_bit_colour_png_decodes_to_the_scaled_colour():
    # decompressionDepth: bgr16 (1000, 20000, 65535) -> bgr8 (4, 78, 255), i.e. RGB (255, 78, 4).
    bgr16 = np.empty((4, 4, 3), np.uint16)
    bgr16[:] = (1000, 20000, 65535)
    assert tuple(decode_compressed_image(png_message(bgr16))[0, 0]) == (255, 78, 4)
    bgra16 = np.empty((4, 4, 4), np.uint16)
    bgra16[:] = (1000, 20000, 65535, 65535)
    assert tuple(decode_compressed_image(png_message(bgra16))[0, 0]) == (255, 78, 4)


def test_eight_bit_grey_png_becomes_grey_rgb():
    # decompressionDepth's mono8 case: 200 stays 200 in every channel.
    assert (decode_compressed_image(png_message(np.full((4, 4), 200, np.uint8))) == 200).all()


@pytest.mark.parametrize("encoding", ["nv12", "nv21"])
def test_semi_planar_yuv420_is_refused_naming_the_encoding(encoding):
    message = SimpleNamespace(encoding=encoding, height=10, width=10, step=10,
                              data=bytes(150))
    with pytest.raises(ImageFieldError) as caught:
        decode_raw_image(message)
    assert caught.value.field == "encoding" and caught.value.fault == "unsupported"


def test_the_16_bit_rule_matches_opencv_convert_to_for_every_value():
    values = np.arange(65536, dtype=np.uint16).reshape(256, 256)
    expected = cv2.convertScaleAbs(values, alpha=255.0 / 65535.0)
    message = SimpleNamespace(encoding="mono16", height=256, width=256, step=512,
                              data=values.astype("<u2").tobytes())
    np.testing.assert_array_equal(decode_raw_image(message)[:, :, 0], expected)
