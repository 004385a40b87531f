"""What a frame becomes before the model: open_clip's evaluation transform done with OpenCV (a
shrink uses ``INTER_AREA`` where PIL's bicubic antialiases), and frame reuse (a grey thumbnail
compared with that of the last *embedded* frame)."""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from functools import lru_cache
from typing import cast

import cv2
import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.errors import ClipStateError, ImageDecodeError

Image = NDArray[np.uint8]
Thumbnail = NDArray[np.float32]
Channels = tuple[float, float, float]

OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)
RESIZE_MODES = ("shortest", "longest", "squash")
INTERPOLATIONS = ("bicubic", "bilinear", "random")


def limit_image_threads(threads: int) -> None:
    """Run OpenCV's work (decoding, resizing, thumbnails) on at most ``threads`` threads."""
    if threads < 1:
        raise ClipStateError(f"image threads {threads}: give at least 1")
    cv2.setNumThreads(threads)


@dataclass(frozen=True)
class PreprocessConfig:
    """How a model wants its input images prepared (open_clip's ``PreprocessCfg``; ``size``:
    ``(height, width)``; ``resize_mode``: ``shortest`` crops, ``longest`` pads, ``squash``)."""

    size: tuple[int, int] = (224, 224)
    mean: Channels = OPENAI_MEAN
    std: Channels = OPENAI_STD
    interpolation: str = "bicubic"
    resize_mode: str = "shortest"
    fill_color: int = 0

    def __post_init__(self) -> None:
        if self.resize_mode not in RESIZE_MODES:
            raise ValueError(f"preprocess resize_mode '{self.resize_mode}' is not one of "
                             f"{RESIZE_MODES}")
        if self.interpolation not in INTERPOLATIONS:
            raise ValueError(f"preprocess interpolation '{self.interpolation}' is not one of "
                             f"{INTERPOLATIONS}")
        if len(self.size) != 2 or min(self.size) < 1:
            raise ValueError(f"preprocess size {self.size} must be (height, width) >= 1")
        if len(self.mean) != 3 or len(self.std) != 3 or min(self.std) <= 0:
            raise ValueError("preprocess mean and std need 3 values each, std > 0")

    @classmethod
    def from_open_clip(cls, cfg: Mapping[str, object]) -> PreprocessConfig:
        """From open_clip's preprocess dict; missing keys take open_clip's defaults."""
        fill_color = cfg.get("fill_color", 0)
        if not isinstance(fill_color, (int, float)):
            raise ValueError(f"preprocess fill_color {fill_color!r} must be a number")
        return cls(
            size=_size_pair(cfg.get("size", 224)),
            # Checked to be 3 values by __post_init__.
            mean=cast(Channels, _channel_values(cfg.get("mean", OPENAI_MEAN), "mean")),
            std=cast(Channels, _channel_values(cfg.get("std", OPENAI_STD), "std")),
            interpolation=str(cfg.get("interpolation", "bicubic")),
            resize_mode=str(cfg.get("resize_mode", "shortest")), fill_color=int(fill_color))


def _size_pair(size: object) -> tuple[int, int]:
    if isinstance(size, int):
        return size, size
    if isinstance(size, (tuple, list)) and len(size) == 2 \
            and all(isinstance(side, int) for side in size):
        return int(size[0]), int(size[1])
    raise ValueError(f"preprocess size {size!r} must be an int or (height, width)")


def _channel_values(value: object, what: str) -> tuple[float, ...]:
    if isinstance(value, (int, float)):
        return (float(value),) * 3
    if isinstance(value, (tuple, list)) and all(isinstance(item, (int, float))
                                                for item in value):
        return tuple(float(item) for item in value)
    raise ValueError(f"preprocess {what} {value!r} must be numbers")


def resized_size(height: int, width: int, config: PreprocessConfig) -> tuple[int, int]:
    """The ``(height, width)`` an image is resized to before cropping or padding."""
    target_h, target_w = config.size
    if config.resize_mode == "squash":
        return target_h, target_w
    if config.resize_mode == "shortest" and target_h == target_w:
        if width <= height:
            return int(target_w * height / width), target_w
        return target_h, int(target_h * width / height)
    ratio_h, ratio_w = height / target_h, width / target_w
    ratio = max(ratio_h, ratio_w) if config.resize_mode == "longest" else min(ratio_h, ratio_w)
    return max(1, round(height / ratio)), max(1, round(width / ratio))


def _resize(image: Image, size: tuple[int, int], interpolation: str) -> Image:
    height, width = image.shape[:2]
    if (height, width) == size:
        return image
    if size[0] < height and size[1] < width:
        flag = cv2.INTER_AREA
    else:
        flag = cv2.INTER_LINEAR if interpolation == "bilinear" else cv2.INTER_CUBIC
    # np.asarray: OpenCV's stubs return an untyped array; no copy is made.
    return np.asarray(cv2.resize(image, (size[1], size[0]), interpolation=flag), dtype=np.uint8)


def _centre_crop_or_pad(image: Image, size: tuple[int, int], fill: int) -> Image:
    target_h, target_w = size
    height, width = image.shape[:2]
    if height < target_h or width < target_w:
        pad_h, pad_w = max(target_h - height, 0), max(target_w - width, 0)
        top, left = pad_h // 2, pad_w // 2
        image = np.asarray(cv2.copyMakeBorder(image, top, pad_h - top, left, pad_w - left,
                                              cv2.BORDER_CONSTANT, value=(fill, fill, fill)),
                           dtype=np.uint8)
        height, width = image.shape[:2]
    top = int(round((height - target_h) / 2.0))
    left = int(round((width - target_w) / 2.0))
    return image[top:top + target_h, left:left + target_w]


def check_image(image: object, *, index: int = 0) -> Image:
    """``image``, checked to be an HxWx3 ``uint8`` array (else ``ImageDecodeError``)."""
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 \
            or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        shape = getattr(image, "shape", None)
        dtype = getattr(image, "dtype", type(image).__name__)
        raise ImageDecodeError(f"image {index}: expected an HxWx3 uint8 RGB array, got "
                               f"shape {shape} dtype {dtype}; decode it with image_decode first")
    return image


def crop_resized(image: Image, config: PreprocessConfig) -> Image:
    """Resize and centre-crop (or pad) one image to ``config.size``, still ``uint8`` RGB."""
    image = check_image(image)
    height, width = image.shape[:2]
    resized_h, resized_w = resized_size(height, width, config)
    target_h, target_w = config.size
    shrinks = resized_h < height and resized_w < width
    if not shrinks or resized_h < target_h or resized_w < target_w:
        resized = _resize(image, (resized_h, resized_w), config.interpolation)
        return _centre_crop_or_pad(resized, config.size, config.fill_color)
    scale_y, scale_x = height / resized_h, width / resized_w
    top = int(round((resized_h - target_h) / 2.0)) * scale_y
    left = int(round((resized_w - target_w) / 2.0)) * scale_x
    row_start, row_stop = round(top), max(round(top) + 1, round(top + target_h * scale_y))
    col_start, col_stop = round(left), max(round(left) + 1, round(left + target_w * scale_x))
    region = image[row_start:min(row_stop, height), col_start:min(col_stop, width)]
    return _resize(region, config.size, config.interpolation)


@lru_cache(maxsize=8)
def _normalisation_table(mean: tuple[float, ...], std: tuple[float, ...]) -> NDArray[np.float32]:
    levels = np.arange(256, dtype=np.float64) / 255.0
    return np.stack([(levels - m) / s for m, s in zip(mean, std)]).astype(np.float32)


def preprocess_batch(images: Sequence[Image], config: PreprocessConfig) -> NDArray[np.float32]:
    """HxWx3 ``uint8`` RGB frames of any sizes to the model's ``(B, 3, H, W)`` float32 batch."""
    height, width = config.size
    table = _normalisation_table(config.mean, config.std)
    batch = np.empty((len(images), 3, height, width), dtype=np.float32)
    for index, image in enumerate(images):
        check_image(image, index=index)
        resized = crop_resized(image, config)
        for channel in range(3):
            np.take(table[channel], resized[..., channel], out=batch[index, channel])
    return batch


# Frame reuse: an unchanged frame reuses the last embedding.

THUMBNAIL_SIZE = (32, 24)
"""(width, height) of the grey thumbnail frames are compared on."""
DEFAULT_REUSE_THRESHOLD = 0.4
"""Mean absolute grey-level difference up to which a frame counts as unchanged."""
DEFAULT_REUSE_MAX_AGE_S = 10.0
"""An embedding is reused for at most this long (a guard against changes under the threshold)."""


@dataclass(frozen=True)
class ReuseConfig:
    """When frames reuse the last embedding (``threshold`` 0: never; ``max_age_s`` 0: any age)."""

    threshold: float = DEFAULT_REUSE_THRESHOLD
    max_age_s: float = DEFAULT_REUSE_MAX_AGE_S

    def __post_init__(self) -> None:
        if not np.isfinite(self.threshold) or self.threshold < 0:
            raise ClipStateError(f"reuse threshold {self.threshold}: give 0 (off) or a "
                                 "positive number of grey levels")
        if not np.isfinite(self.max_age_s) or self.max_age_s < 0:
            raise ClipStateError(f"reuse max age {self.max_age_s} s: give 0 (no limit) or a "
                                 "positive number of seconds")

    @property
    def enabled(self) -> bool:
        return self.threshold > 0


def thumbnail(image: Image) -> Thumbnail:
    """The grey ``THUMBNAIL_SIZE`` ``float32`` thumbnail, by area averaging."""
    grey = np.asarray(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY),
                      dtype=np.uint8)
    columns, rows = THUMBNAIL_SIZE
    height, width = grey.shape
    if height % rows or width % columns:
        return np.asarray(cv2.resize(grey.astype(np.float32), THUMBNAIL_SIZE,
                                     interpolation=cv2.INTER_AREA), dtype=np.float32)
    return block_means(grey, rows=rows, columns=columns)


def block_means(grey: NDArray[np.uint8], *, rows: int, columns: int) -> Thumbnail:
    """The ``float32`` mean of each of ``rows`` x ``columns`` equal blocks of ``grey``."""
    height, width = grey.shape
    block_height, block_width = height // rows, width // columns
    runs = cv2.reduce(np.ascontiguousarray(grey).reshape(height * columns, block_width), 1,
                      cv2.REDUCE_SUM, dtype=cv2.CV_32S)  # each row's run across one block
    sums = np.asarray(runs).reshape(rows, block_height, columns).sum(axis=1, dtype=np.int64)
    return (sums / (block_height * block_width)).astype(np.float32)


class FrameReuse:
    """One camera's last embedded frame, and whether the next frame may reuse it."""

    def __init__(self, config: ReuseConfig | None = None):
        self.config = config or ReuseConfig()
        self._thumbnail: Thumbnail | None = None
        self._embedding: NDArray[np.float32] | None = None
        self._embedded_at = 0.0

    def lookup(self, image: Image, *, now_s: float
               ) -> tuple[NDArray[np.float32] | None, Thumbnail | None]:
        """The embedding ``image`` may reuse (``None``: embed it) and its thumbnail for
        :meth:`remember` (``None`` while reuse is off); ``now_s``: any monotonic clock."""
        if not self.config.enabled:
            return None, None
        small = thumbnail(image)
        last = self._thumbnail
        if last is None or self._embedding is None or last.shape != small.shape:
            return None, small
        young = self.config.max_age_s <= 0 or now_s - self._embedded_at < self.config.max_age_s
        if young and float(np.mean(np.abs(small - last))) <= self.config.threshold:
            return self._embedding, small
        return None, small

    def remember(self, small: Thumbnail | None, embedding: NDArray[np.float32], *,
                 now_s: float) -> None:
        """Keep a freshly embedded frame's thumbnail and embedding (no-op while off)."""
        if small is None:
            return
        self._thumbnail, self._embedding, self._embedded_at = small, embedding, now_s
