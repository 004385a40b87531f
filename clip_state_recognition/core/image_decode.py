"""Decoding ``sensor_msgs/Image`` and ``CompressedImage``-shaped messages to HxWx3 RGB.

Duck-typed, no ROS import; errors are ``ImageFieldError``s naming the field at fault. Encodings
follow ``sensor_msgs/image_encodings.hpp`` (``yuv422`` is UYVY, ``yuv422_yuy2`` or ``yuyv``
YUYV); 16-bit samples become 8-bit as ``cv_bridge`` does (Bayer demosaiced at 16 bits first).
Compressed payloads are JPEG or PNG by the data's signature; bytes after the end marker pass.
"""

from __future__ import annotations

import struct
from collections.abc import Buffer, Callable
from dataclasses import dataclass
from typing import Literal

import cv2
import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.errors import ImageFieldError

MAX_SIDE = 16384
RGB = NDArray[np.uint8]
type Pixels = NDArray[np.generic[object]]
type Converter = Callable[[Pixels], Pixels]
MAX_PIXELS = 50_000_000
MAX_COMPRESSED_BYTES = 64 * 1024 * 1024


@dataclass(frozen=True)
class _RawLayout:
    channels: int
    dtype: str
    to_rgb: Converter
    even_width: bool = False


def _identity(pixels: Pixels) -> Pixels:
    return pixels


def _drop_last_channel(pixels: Pixels) -> Pixels:
    return pixels[:, :, :3]


def _reverse_channels(pixels: Pixels) -> Pixels:
    return pixels[:, :, 2::-1]


def _gray_to_rgb(pixels: Pixels) -> Pixels:
    return np.repeat(pixels[:, :, None], 3, axis=2)


def _cv_convert(code: int) -> Converter:
    def convert(pixels: Pixels) -> Pixels:
        return np.asarray(cv2.cvtColor(np.ascontiguousarray(pixels), code))
    return convert


def scale_16_to_8(samples: Pixels) -> NDArray[np.uint8]:
    """16-bit samples as 8-bit ones, exactly as ``cv_bridge`` rounds them."""
    wide = samples.astype(np.uint32)
    return ((wide * 255 + 32767) // 65535).astype(np.uint8)


def _sixteen_to_eight(inner: Converter) -> Converter:
    def convert(pixels: Pixels) -> Pixels:
        return inner(scale_16_to_8(pixels))
    return convert


def _demosaic_16(code: int) -> Converter:
    def convert(pixels: Pixels) -> Pixels:
        native = np.ascontiguousarray(pixels, dtype=np.uint16)
        return scale_16_to_8(np.asarray(cv2.cvtColor(native, code)))
    return convert


_RAW_LAYOUTS: dict[str, _RawLayout] = {
    "rgb8": _RawLayout(3, "u1", _identity),
    "bgr8": _RawLayout(3, "u1", _reverse_channels),
    "rgba8": _RawLayout(4, "u1", _drop_last_channel),
    "bgra8": _RawLayout(4, "u1", _reverse_channels),
    "mono8": _RawLayout(1, "u1", _gray_to_rgb),
    "rgb16": _RawLayout(3, "u2", _sixteen_to_eight(_identity)),
    "bgr16": _RawLayout(3, "u2", _sixteen_to_eight(_reverse_channels)),
    "rgba16": _RawLayout(4, "u2", _sixteen_to_eight(_drop_last_channel)),
    "bgra16": _RawLayout(4, "u2", _sixteen_to_eight(_reverse_channels)),
    "mono16": _RawLayout(1, "u2", _sixteen_to_eight(_gray_to_rgb)),
    "yuv422": _RawLayout(2, "u1", _cv_convert(cv2.COLOR_YUV2RGB_UYVY), even_width=True),
    "uyvy": _RawLayout(2, "u1", _cv_convert(cv2.COLOR_YUV2RGB_UYVY), even_width=True),
    "yuv422_yuy2": _RawLayout(2, "u1", _cv_convert(cv2.COLOR_YUV2RGB_YUY2), even_width=True),
    "yuyv": _RawLayout(2, "u1", _cv_convert(cv2.COLOR_YUV2RGB_YUY2), even_width=True),
    # OpenCV names a Bayer pattern by the second row's first two pixels.
    "bayer_rggb8": _RawLayout(1, "u1", _cv_convert(cv2.COLOR_BayerBG2RGB)),
    "bayer_bggr8": _RawLayout(1, "u1", _cv_convert(cv2.COLOR_BayerRG2RGB)),
    "bayer_gbrg8": _RawLayout(1, "u1", _cv_convert(cv2.COLOR_BayerGR2RGB)),
    "bayer_grbg8": _RawLayout(1, "u1", _cv_convert(cv2.COLOR_BayerGB2RGB)),
    "bayer_rggb16": _RawLayout(1, "u2", _demosaic_16(cv2.COLOR_BayerBG2RGB)),
    "bayer_bggr16": _RawLayout(1, "u2", _demosaic_16(cv2.COLOR_BayerRG2RGB)),
    "bayer_gbrg16": _RawLayout(1, "u2", _demosaic_16(cv2.COLOR_BayerGR2RGB)),
    "bayer_grbg16": _RawLayout(1, "u2", _demosaic_16(cv2.COLOR_BayerGB2RGB)),
}

SUPPORTED_ENCODINGS: tuple[str, ...] = tuple(_RAW_LAYOUTS)
SUPPORTED_FORMATS: tuple[str, ...] = ("jpeg", "png")

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _byte_view(data: object, *, source: str | None) -> NDArray[np.uint8]:
    if isinstance(data, np.ndarray):
        if data.dtype != np.uint8:
            raise ImageFieldError(f"expected uint8 bytes, got an array of {data.dtype}",
                                  field="data", source=source)
        return data.reshape(-1)
    if isinstance(data, Buffer):
        try:
            return np.frombuffer(data, dtype=np.uint8)
        except (TypeError, ValueError, BufferError):
            pass
    try:
        return np.asarray(data, dtype=np.uint8).reshape(-1)
    except (TypeError, ValueError, OverflowError) as error:
        raise ImageFieldError(f"is not a byte sequence ({type(data).__name__})",
                              field="data", source=source) from error


def _field(message: object, name: str, *, source: str | None) -> object:
    try:
        return getattr(message, name)
    except AttributeError as error:
        raise ImageFieldError("is missing from the message", field=name, fault="missing",
                              source=source) from error


def _dimension(message: object, name: str, *, source: str | None) -> int:
    value = _field(message, name, source=source)
    if isinstance(value, bool) or not isinstance(value, (int, np.integer)):
        raise ImageFieldError(f"must be an integer, got {value!r}", field=name, source=source)
    return int(value)


def _check_size(height: int, width: int, *, source: str | None, what: str = "") -> None:
    for name, value in (("height", height), ("width", width)):
        if value <= 0:
            raise ImageFieldError(f"{what}is {value}: the image is empty", field=name,
                                  fault="empty", source=source)
        if value > MAX_SIDE:
            raise ImageFieldError(f"{what}is {value}, more than {MAX_SIDE} pixels",
                                  field=name, fault="too-large", source=source)
    if height * width > MAX_PIXELS:
        raise ImageFieldError(f"{what}{width}x{height} is more than {MAX_PIXELS} pixels",
                              field="height", fault="too-large", source=source)


def decode_raw_image(message: object, *, source: str | None = None) -> RGB:
    """Decode a ``sensor_msgs/Image``-shaped message to RGB (maybe a view of ``message.data``)."""
    encoding = _field(message, "encoding", source=source)
    if not isinstance(encoding, str):
        raise ImageFieldError(f"must be a string, got {encoding!r}", field="encoding",
                              source=source)
    layout = _RAW_LAYOUTS.get(encoding.strip().lower())
    if layout is None:
        raise ImageFieldError(f"'{encoding}' is not supported; use one of "
                              f"{', '.join(SUPPORTED_ENCODINGS)}", field="encoding",
                              fault="unsupported", source=source)
    height = _dimension(message, "height", source=source)
    width = _dimension(message, "width", source=source)
    step = _dimension(message, "step", source=source)
    _check_size(height, width, source=source)
    if layout.even_width and width % 2:
        raise ImageFieldError(f"is {width}; {encoding} packs two pixels together, so it "
                              "must be even", field="width", fault="odd", source=source)
    item_size = np.dtype(layout.dtype).itemsize
    row_bytes = width * layout.channels * item_size
    if step < row_bytes:
        raise ImageFieldError(f"is {step}, shorter than one row of {width} {encoding} pixels "
                              f"({row_bytes} bytes)", field="step", fault="too-short",
                              source=source)
    if step % item_size:
        raise ImageFieldError(f"is {step}, not a multiple of the {item_size}-byte sample",
                              field="step", source=source)
    data = _byte_view(_field(message, "data", source=source), source=source)
    if data.size != step * height:
        raise ImageFieldError(f"holds {data.size} bytes but step * height = {step} * "
                              f"{height} = {step * height}", field="data",
                              fault="size-mismatch", source=source)
    big_endian = item_size > 1 and bool(getattr(message, "is_bigendian", 0))
    byte_order: Literal[">", "<"] = ">" if big_endian else "<"
    samples = data.view(np.dtype(layout.dtype).newbyteorder(byte_order) if item_size > 1
                        else np.uint8)
    rows = samples.reshape(height, step // item_size)[:, :width * layout.channels]
    pixels = rows if layout.channels == 1 else rows.reshape(height, width, layout.channels)
    return np.ascontiguousarray(layout.to_rgb(pixels))


_PNG_IEND = b"\x00\x00\x00\x00IEND"
_JPEG_EOI = b"\xff\xd9"
_JPEG_FRAME_MARKERS = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB,
                                 0xCD, 0xCE, 0xCF))
_JPEG_START_OF_SCAN = 0xDA


def _jpeg_header(data: bytes) -> tuple[tuple[int, int] | None, int | None]:
    """The first start-of-frame's ``(height, width)`` and start-of-scan's offset, if found."""
    size: tuple[int, int] | None = None
    position = 2
    while position + 4 <= len(data):
        if data[position] != 0xFF:
            return size, None
        marker = data[position + 1]
        if marker == 0xFF:
            position += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            position += 2
            continue
        if marker == _JPEG_START_OF_SCAN:
            return size, position
        length = int.from_bytes(data[position + 2:position + 4], "big")
        if length < 2:
            return size, None
        if marker in _JPEG_FRAME_MARKERS and size is None and position + 9 <= len(data):
            size = (int.from_bytes(data[position + 5:position + 7], "big"),
                    int.from_bytes(data[position + 7:position + 9], "big"))
        position += 2 + length
    return size, None


def _check_jpeg(data: bytes, *, source: str | None) -> tuple[int, int]:
    """The JPEG's ``(height, width)``; raises if the header or the end marker is missing."""
    size, scan_offset = _jpeg_header(data)
    if size is None:
        raise ImageFieldError("JPEG header is corrupt (no start-of-frame marker with the "
                              "image size)", field="data", fault="corrupt", source=source)
    if scan_offset is None:
        raise ImageFieldError("JPEG is truncated (no start-of-scan marker after the headers)",
                              field="data", fault="truncated", source=source)
    if data.rfind(_JPEG_EOI, scan_offset) < 0:
        raise ImageFieldError("JPEG is truncated (no end-of-image marker)", field="data",
                              fault="truncated", source=source)
    return size


def _check_png(data: bytes, *, source: str | None) -> tuple[int, int]:
    """The PNG's ``(height, width)``; raises if the header or the ``IEND`` chunk is missing."""
    if len(data) < 24 or data[12:16] != b"IHDR":
        raise ImageFieldError("PNG header is corrupt (no IHDR chunk with the image size)",
                              field="data", fault="corrupt", source=source)
    if data.rfind(_PNG_IEND, 33) < 0:
        raise ImageFieldError("PNG is truncated (no IEND chunk)", field="data",
                              fault="truncated", source=source)
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


def _decoded_to_rgb(decoded: Pixels, *, stored_rgb: bool, kind: str, source: str | None) -> RGB:
    """OpenCV's decoded array (grey, BGR or BGRA; 8 or 16 bits) as ``uint8`` RGB."""
    if decoded.dtype == np.uint16:
        decoded = scale_16_to_8(decoded)
    elif decoded.dtype != np.uint8:
        raise ImageFieldError(f"{kind} decoded to {decoded.dtype} samples; expected 8 or 16 "
                              "bits", field="data", fault="unsupported", source=source)
    channels = 1 if decoded.ndim == 2 else decoded.shape[2]
    if channels == 1:
        return np.asarray(_gray_to_rgb(decoded.reshape(decoded.shape[:2])), dtype=np.uint8)
    if channels not in (3, 4):
        raise ImageFieldError(f"{kind} decoded to {channels} channels; expected 1, 3 or 4",
                              field="data", fault="unsupported", source=source)
    colour = decoded[:, :, :3]
    return np.ascontiguousarray(colour if stored_rgb else colour[:, :, ::-1])


def decode_compressed_image(message: object, *, source: str | None = None) -> RGB:
    """Decode a ``sensor_msgs/CompressedImage``-shaped message (JPEG or PNG) to RGB; ``format``
    only gives the colour order (``"... compressed rgb8"``) and refuses ``compressedDepth``."""
    image_format = _field(message, "format", source=source)
    if not isinstance(image_format, str):
        raise ImageFieldError(f"must be a string, got {image_format!r}", field="format",
                              source=source)
    lowered = image_format.lower()
    if "compresseddepth" in lowered:
        raise ImageFieldError(f"'{image_format}' is a depth image; state recognition needs "
                              "a colour camera", field="format", fault="depth", source=source)
    data = _byte_view(_field(message, "data", source=source), source=source)
    if data.size == 0:
        raise ImageFieldError("is empty", field="data", fault="empty", source=source)
    if data.size > MAX_COMPRESSED_BYTES:
        raise ImageFieldError(f"holds {data.size} bytes, more than {MAX_COMPRESSED_BYTES}",
                              field="data", fault="too-large", source=source)
    head = data[:64].tobytes()
    if head.startswith(_JPEG_MAGIC):
        kind, flags = "JPEG", cv2.IMREAD_COLOR | cv2.IMREAD_IGNORE_ORIENTATION
        size = _check_jpeg(data.tobytes(), source=source)
    elif head.startswith(_PNG_MAGIC):
        kind, flags = "PNG", cv2.IMREAD_UNCHANGED
        size = _check_png(data.tobytes(), source=source)
    else:
        raise ImageFieldError(f"is neither JPEG nor PNG (format '{image_format}'; starts "
                              f"with {head[:4].hex()})", field="data", fault="unsupported",
                              source=source)
    _check_size(*size, source=source, what=f"{kind} header says ")
    decoded = cv2.imdecode(data, flags)
    if decoded is None or decoded.size == 0:
        raise ImageFieldError(f"{kind} data is corrupt (OpenCV cannot decode it)",
                              field="data", fault="corrupt", source=source)
    if decoded.shape[:2] != tuple(size):
        raise ImageFieldError(f"{kind} decoded to {decoded.shape[1]}x{decoded.shape[0]} but its "
                              f"header says {size[1]}x{size[0]}", field="data", source=source)
    return _decoded_to_rgb(np.asarray(decoded), stored_rgb="compressed rgb" in lowered, kind=kind,
                           source=source)


@dataclass(frozen=True)
class SerializedImage[H]:
    """A ``sensor_msgs/Image`` read from its CDR bytes; ``data`` is a view of them."""

    header: H
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: memoryview


# CDR encapsulation ids (XCDR1, plain XCDR2: alike for a type with no 8-byte member).
_CDR_BYTE_ORDERS = {b"\x00\x00": ">", b"\x00\x01": "<", b"\x00\x06": ">", b"\x00\x07": "<"}


def read_serialized_image[H](raw: bytes, make_header: Callable[[int, int, str], H]
                             ) -> SerializedImage[H] | None:
    """Read a serialized ``sensor_msgs/Image`` (CDR) without converting its pixels, its header
    built by ``make_header(sec, nanosec, frame_id)``; ``None`` when the bytes do not add up."""
    view = memoryview(raw)
    order = _CDR_BYTE_ORDERS.get(bytes(view[:2]))
    if order is None:
        return None
    body = view[4:]
    try:
        sec, nanosec, length = struct.unpack_from(order + "iII", body, 0)
        end = 12 + length
        frame_id = bytes(body[12:end - 1]).decode()
        end += -end % 4
        height, width, length = struct.unpack_from(order + "III", body, end)
        end += 12 + length
        encoding = bytes(body[end - length:end - 1]).decode()
        is_bigendian = body[end]
        end += 1 + (-(end + 1) % 4)
        step, length = struct.unpack_from(order + "II", body, end)
        end += 8
    except (struct.error, UnicodeDecodeError, IndexError):
        return None
    if end + length > len(body) or len(body) - (end + length) > 3:
        return None
    return SerializedImage(header=make_header(sec, nanosec, frame_id), height=height,
                           width=width, encoding=encoding, is_bigendian=is_bigendian,
                           step=step, data=body[end:end + length])


def decode_image_message(message: object, *, source: str | None = None) -> RGB:
    """Decode either kind of image message (``format`` without ``encoding``: compressed)."""
    if hasattr(message, "format") and not hasattr(message, "encoding"):
        return decode_compressed_image(message, source=source)
    return decode_raw_image(message, source=source)
