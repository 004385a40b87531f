"""One decoder for ``sensor_msgs/Image`` and ``sensor_msgs/CompressedImage``-shaped messages.

Duck-typed: any object with the message's fields works, an ``rclpy`` message, a ``rosbags``
message or a ``types.SimpleNamespace``:

* raw images: ``encoding``, ``height``, ``width``, ``step``, ``data`` (and optionally
  ``is_bigendian``);
* compressed images: ``format``, ``data`` (JPEG or PNG; the format is taken from the data).

Every decoder returns an ``HxWx3`` ``uint8`` RGB array (possibly a read-only view of the
message data) and raises :class:`~clip_state_recognition.errors.ImageFieldError` (an
:class:`~clip_state_recognition.errors.ImageDecodeError`) naming the field at fault and what
is wrong. Nothing here imports ROS.

Encodings follow ``sensor_msgs/image_encodings.hpp``: ``yuv422`` is UYVY and
``yuv422_yuy2`` (alias ``yuyv``) is YUYV. 16-bit samples (``rgb16``, ``mono16``,
``bayer_*16``, 16-bit PNG) are scaled to 8 bits as ``cv_bridge`` does
(``convertTo(CV_8U, 255.0 / 65535.0)``): ``round(v * 255 / 65535)``, so 65535 stays 255 and
1000 becomes 4; Bayer mosaics are demosaiced at 16 bits first.

Compressed payloads are decoded by OpenCV with ``IMREAD_COLOR`` (JPEG) or
``IMREAD_UNCHANGED`` (PNG, to see 16-bit and alpha) and converted here, so the same code runs
on OpenCV 4.6 (Ubuntu 24.04's ``python3-opencv``, no ``IMREAD_COLOR_RGB``) and on 5.x.
Bytes after the end-of-image marker (zero-padded V4L2/UVC MJPEG buffers, anything after a
PNG's ``IEND``) and APP segments of any size before the frame header are accepted.

A raw image can also be read straight from its serialized (CDR) bytes
(:func:`read_serialized_image`): the node takes camera frames that way, so the pixels are
viewed where the middleware put them instead of being copied into a Python message first.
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
"""Largest accepted width or height, in pixels."""
RGB = NDArray[np.uint8]
"""A decoded HxWx3 RGB frame."""
type Pixels = NDArray[np.generic[object]]
"""A raw frame's samples as stored (8 or 16 bits), on their way to RGB."""
type Converter = Callable[[Pixels], Pixels]
"""Turns one raw layout's samples into HxWx3 RGB (8 bits at the end of every chain)."""
MAX_PIXELS = 50_000_000
"""Largest accepted ``width * height``: anything bigger is a corrupt header, not a camera."""
MAX_COMPRESSED_BYTES = 64 * 1024 * 1024
"""Largest accepted compressed payload."""


@dataclass(frozen=True)
class _RawLayout:
    """How one raw encoding is laid out and turned into RGB."""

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
    """16-bit samples as 8-bit ones, rounded as ``cv_bridge`` (``round(v * 255 / 65535)``).

    Exact integer arithmetic: ``v * 255 / 65535`` never lies half-way between two integers,
    so this equals OpenCV's ``convertTo(CV_8U, 255.0 / 65535.0)`` for every value.
    """
    wide = samples.astype(np.uint32)
    return ((wide * 255 + 32767) // 65535).astype(np.uint8)


def _sixteen_to_eight(inner: Converter) -> Converter:
    def convert(pixels: Pixels) -> Pixels:
        return inner(scale_16_to_8(pixels))
    return convert


def _demosaic_16(code: int) -> Converter:
    """Demosaic a 16-bit Bayer mosaic at full depth, then scale to 8 bits."""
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
"""Raw ``sensor_msgs/Image`` encodings :func:`decode_raw_image` accepts."""
SUPPORTED_FORMATS: tuple[str, ...] = ("jpeg", "png")
"""Compressed payloads :func:`decode_compressed_image` accepts."""

_JPEG_MAGIC = b"\xff\xd8\xff"
_PNG_MAGIC = b"\x89PNG\r\n\x1a\n"


def _byte_view(data: object, *, source: str | None) -> NDArray[np.uint8]:
    """The message's ``data`` as a flat ``uint8`` array, without copying where possible."""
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
    """Decode a ``sensor_msgs/Image``-shaped message to RGB.

    Args:
        message: An object with ``encoding``, ``height``, ``width``, ``step`` and ``data``
            (``is_bigendian`` is read when present).
        source: The topic or file the message came from, named in errors.

    Returns:
        An ``(height, width, 3)`` ``uint8`` RGB array; it may be a read-only view of
        ``message.data``.

    Raises:
        ImageFieldError: The encoding is unknown, a size is zero or absurd, ``step`` is
            shorter than a row, or ``step * height`` differs from the data length.
    """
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
    if layout.channels == 1:
        pixels = rows
    else:
        pixels = rows.reshape(height, width, layout.channels)
    return np.ascontiguousarray(layout.to_rgb(pixels))


_PNG_IEND = b"\x00\x00\x00\x00IEND"
_JPEG_EOI = b"\xff\xd9"
_JPEG_FRAME_MARKERS = frozenset((0xC0, 0xC1, 0xC2, 0xC3, 0xC5, 0xC6, 0xC7, 0xC9, 0xCA, 0xCB,
                                 0xCD, 0xCE, 0xCF))
_JPEG_START_OF_SCAN = 0xDA


def _png_size(data: bytes) -> tuple[int, int] | None:
    if len(data) < 24 or data[12:16] != b"IHDR":
        return None
    return int.from_bytes(data[20:24], "big"), int.from_bytes(data[16:20], "big")


@dataclass(frozen=True)
class _JpegHeader:
    """What the marker walk found: the frame size and where the entropy-coded scan starts."""

    size: tuple[int, int] | None
    scan_offset: int | None


def _jpeg_header(data: bytes) -> _JpegHeader:
    """Walk the JPEG marker segments (of any size) up to the first start-of-scan.

    Returns the ``(height, width)`` of the first start-of-frame marker and the offset of the
    first start-of-scan marker, each ``None`` when the walk does not reach it.
    """
    size: tuple[int, int] | None = None
    position = 2
    while position + 4 <= len(data):
        if data[position] != 0xFF:
            return _JpegHeader(size, None)
        marker = data[position + 1]
        if marker == 0xFF:
            position += 1
            continue
        if marker in (0xD8, 0x01) or 0xD0 <= marker <= 0xD7:
            position += 2
            continue
        if marker == _JPEG_START_OF_SCAN:
            return _JpegHeader(size, position)
        length = int.from_bytes(data[position + 2:position + 4], "big")
        if length < 2:
            return _JpegHeader(size, None)
        if marker in _JPEG_FRAME_MARKERS and size is None and position + 9 <= len(data):
            size = (int.from_bytes(data[position + 5:position + 7], "big"),
                    int.from_bytes(data[position + 7:position + 9], "big"))
        position += 2 + length
    return _JpegHeader(size, None)


def _check_jpeg(data: bytes, *, source: str | None) -> tuple[int, int]:
    """The JPEG's ``(height, width)``; raises if the header or the end marker is missing.

    The end-of-image marker is looked for anywhere after the start of the scan (entropy-coded
    data cannot contain it), so padding or other bytes after it do not matter.
    """
    header = _jpeg_header(data)
    if header.size is None:
        raise ImageFieldError("JPEG header is corrupt (no start-of-frame marker with the "
                              "image size)", field="data", fault="corrupt", source=source)
    if header.scan_offset is None:
        raise ImageFieldError("JPEG is truncated (no start-of-scan marker after the headers)",
                              field="data", fault="truncated", source=source)
    if data.rfind(_JPEG_EOI, header.scan_offset) < 0:
        raise ImageFieldError("JPEG is truncated (no end-of-image marker)", field="data",
                              fault="truncated", source=source)
    return header.size


def _check_png(data: bytes, *, source: str | None) -> tuple[int, int]:
    """The PNG's ``(height, width)``; raises if the header or the ``IEND`` chunk is missing."""
    size = _png_size(data[:64])
    if size is None:
        raise ImageFieldError("PNG header is corrupt (no IHDR chunk with the image size)",
                              field="data", fault="corrupt", source=source)
    if data.rfind(_PNG_IEND, 33) < 0:
        raise ImageFieldError("PNG is truncated (no IEND chunk)", field="data",
                              fault="truncated", source=source)
    return size


def _decoded_to_rgb(decoded: Pixels, *, stored_rgb: bool, kind: str,
                    source: str | None) -> RGB:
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
    """Decode a ``sensor_msgs/CompressedImage``-shaped message (JPEG or PNG) to RGB.

    The payload's own signature decides JPEG or PNG; ``format`` is read only for the colour
    order (``"... compressed rgb8"`` means the publisher stored RGB where BGR is usual) and
    to reject depth images (``compressedDepth``). Grey, 16-bit and alpha PNGs become 8-bit
    RGB (16-bit scaled as ``cv_bridge`` does, alpha dropped).

    Args:
        message: An object with ``format`` and ``data``.
        source: The topic or file the message came from, named in errors.

    Returns:
        An ``(height, width, 3)`` ``uint8`` RGB array.

    Raises:
        ImageFieldError: The payload is empty, neither JPEG nor PNG, truncated, corrupt, or
            declares an absurd size.
    """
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
        raise ImageFieldError(f"{kind} decoded to {decoded.shape[1]}x"
                              f"{decoded.shape[0]} but its header says {size[1]}x{size[0]}",
                              field="data", source=source)
    return _decoded_to_rgb(np.asarray(decoded), stored_rgb="compressed rgb" in lowered, kind=kind,
                           source=source)


@dataclass(frozen=True)
class SerializedImage[H]:
    """A ``sensor_msgs/Image`` read from its CDR bytes, its pixels not copied.

    It has the fields :func:`decode_raw_image` reads; ``data`` is a view of the bytes.

    Attributes:
        header: What the caller's ``make_header`` made of the stamp and ``frame_id``.
    """

    header: H
    height: int
    width: int
    encoding: str
    is_bigendian: int
    step: int
    data: memoryview


_CDR_BYTE_ORDERS = {b"\x00\x00": ">", b"\x00\x01": "<", b"\x00\x06": ">", b"\x00\x07": "<"}
"""CDR encapsulation ids (XCDR1 and plain XCDR2) to byte order; for this message type, with
no 8-byte member, both versions lay it out alike."""


def read_serialized_image[H](raw: bytes, make_header: Callable[[int, int, str], H]
                             ) -> SerializedImage[H] | None:
    """Read a serialized ``sensor_msgs/Image`` without converting its pixels.

    Args:
        raw: The message's bytes as the middleware delivers them (CDR encapsulation first).
        make_header: Builds the header from ``(sec, nanosec, frame_id)``.

    Returns:
        The image, or ``None`` when the bytes are not a CDR layout read here or do not add up
        (the caller then deserializes them the general way, which says what is wrong).
    """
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


def is_compressed_message(message: object) -> bool:
    """Whether ``message`` looks like a ``CompressedImage`` (has ``format``, no ``encoding``)."""
    return hasattr(message, "format") and not hasattr(message, "encoding")


def decode_image_message(message: object, *, source: str | None = None) -> RGB:
    """Decode either kind of image message to RGB (see the module docstring).

    Args:
        message: An ``Image``- or ``CompressedImage``-shaped object.
        source: The topic or file the message came from, named in errors.

    Returns:
        An ``(height, width, 3)`` ``uint8`` RGB array.

    Raises:
        ImageFieldError: The message cannot be decoded; the error names the field.
    """
    if is_compressed_message(message):
        return decode_compressed_image(message, source=source)
    return decode_raw_image(message, source=source)
