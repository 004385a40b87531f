"""RGB arrays as ``sensor_msgs/Image`` and ``CompressedImage`` fields: the inverse of
:mod:`~clip_state_recognition.core.image_decode`, for bag writers and test publishers."""

from __future__ import annotations

from typing import Any

import cv2
import numpy as np

from clip_state_recognition.core.image_decode import SUPPORTED_ENCODINGS, SUPPORTED_FORMATS
from clip_state_recognition.errors import ImageDecodeError


def _rgb_to_yuv(rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """BT.601 limited-range Y, U, V planes (the inverse of OpenCV's YUV2RGB conversions)."""
    red, green, blue = (rgb[:, :, index].astype(np.float32) for index in range(3))
    return (16 + 0.257 * red + 0.504 * green + 0.098 * blue,
            128 - 0.148 * red - 0.291 * green + 0.439 * blue,
            128 + 0.439 * red - 0.368 * green - 0.071 * blue)


def _pack_yuv422(rgb: np.ndarray, *, luma_first: bool) -> np.ndarray:
    if rgb.shape[1] % 2:
        raise ImageDecodeError("YUV 4:2:2 needs an even width")
    luma, blue_difference, red_difference = _rgb_to_yuv(rgb)
    chroma = np.empty_like(luma)
    chroma[:, 0::2] = (blue_difference[:, 0::2] + blue_difference[:, 1::2]) / 2
    chroma[:, 1::2] = (red_difference[:, 0::2] + red_difference[:, 1::2]) / 2
    packed = np.stack((luma, chroma) if luma_first else (chroma, luma), axis=2)
    return np.clip(np.rint(packed), 0, 255).astype(np.uint8)


def _bayer_mosaic(rgb: np.ndarray, pattern: str) -> np.ndarray:
    channel_of = {"r": 0, "g": 1, "b": 2}
    mosaic = np.empty(rgb.shape[:2], rgb.dtype)
    for index, letter in enumerate(pattern):
        row, column = divmod(index, 2)
        mosaic[row::2, column::2] = rgb[row::2, column::2, channel_of[letter]]
    return mosaic


def _encode_pixels(rgb: np.ndarray, encoding: str) -> np.ndarray:
    if encoding in ("yuv422", "uyvy", "yuv422_yuy2", "yuyv"):
        return _pack_yuv422(rgb, luma_first=encoding in ("yuv422_yuy2", "yuyv"))
    wide = encoding.endswith("16")  # 16-bit samples: the 8-bit ones times 257
    if encoding.startswith("bayer_") and encoding in SUPPORTED_ENCODINGS:
        pattern = encoding[len("bayer_"):len("bayer_") + 4]
        return _bayer_mosaic(rgb.astype(np.uint16) * 257 if wide else rgb, pattern)
    order = encoding.removesuffix("16").removesuffix("8")
    if order not in ("rgb", "bgr", "rgba", "bgra", "mono") or encoding not in SUPPORTED_ENCODINGS:
        raise ImageDecodeError(f"cannot encode to '{encoding}'; use one of "
                               f"{', '.join(SUPPORTED_ENCODINGS)}")
    if order == "mono":
        pixels = cv2.cvtColor(np.ascontiguousarray(rgb), cv2.COLOR_RGB2GRAY)
    else:
        pixels = rgb[:, :, ::-1] if order.startswith("b") else rgb
    if order.endswith("a"):
        pixels = np.concatenate([pixels, np.full(rgb.shape[:2] + (1,), 255, np.uint8)], axis=2)
    return pixels.astype(np.uint16) * 257 if wide else pixels


def _rgb_array(rgb: np.ndarray) -> np.ndarray:
    image = np.asarray(rgb)
    if image.ndim != 3 or image.shape[2] != 3 or image.dtype != np.uint8:
        raise ImageDecodeError(f"expected an HxWx3 uint8 RGB array, got {image.shape} "
                               f"{image.dtype}")
    return image


def encode_image_fields(rgb: np.ndarray, encoding: str = "rgb8", *, row_padding: int = 0,
                        big_endian: bool = False) -> dict[str, Any]:
    """``sensor_msgs/Image`` fields of ``rgb`` in ``encoding``; ``row_padding`` bytes end rows."""
    image = _rgb_array(rgb)
    if row_padding < 0:
        raise ImageDecodeError(f"row_padding must be >= 0, got {row_padding}")
    pixels = _encode_pixels(image, encoding)
    if pixels.dtype == np.uint16:
        pixels = pixels.astype(">u2" if big_endian else "<u2")
    height, width = image.shape[:2]
    rows = np.ascontiguousarray(pixels).reshape(height, -1).view(np.uint8)
    if row_padding:
        rows = np.concatenate([rows, np.zeros((height, row_padding), np.uint8)], axis=1)
    return {"height": height, "width": width, "encoding": encoding,
            "is_bigendian": int(big_endian and pixels.dtype.itemsize > 1),
            "step": rows.shape[1], "data": rows.tobytes()}


def encode_compressed_fields(rgb: np.ndarray, image_format: str = "jpeg", *,
                             quality: int = 90) -> dict[str, Any]:
    """The ``format`` and ``data`` of a ``sensor_msgs/CompressedImage`` of ``rgb`` (jpeg, png)."""
    image = _rgb_array(rgb)
    if image_format not in SUPPORTED_FORMATS:
        raise ImageDecodeError(f"cannot compress to '{image_format}'; use jpeg or png")
    bgr = np.ascontiguousarray(image[:, :, ::-1])
    if image_format == "jpeg":
        ok, buffer = cv2.imencode(".jpg", bgr, [cv2.IMWRITE_JPEG_QUALITY, int(quality)])
    else:
        ok, buffer = cv2.imencode(".png", bgr)
    if not ok:
        raise ImageDecodeError(f"OpenCV could not encode a {image.shape} image as {image_format}")
    return {"format": f"rgb8; {image_format} compressed bgr8", "data": buffer.tobytes()}
