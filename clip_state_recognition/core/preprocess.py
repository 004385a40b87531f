"""What a frame becomes before the model: its model input, and whether it changed at all.

**Model input.** CLIP image preprocessing straight from HxWx3 ``uint8`` RGB arrays, with
OpenCV. This reproduces open_clip's evaluation transform
(``image_transform_v2(cfg, is_train=False)``: resize, centre crop or pad, scale to [0, 1],
normalise with the model's mean and std) without the round trip through PIL, so a camera
frame goes from the decoder to the model in one resize and one table look-up per channel.

Differences from PIL that remain, and why they are small: PIL's bicubic filter widens with
the scale factor when it shrinks an image (antialiasing); here a shrink uses OpenCV's
``INTER_AREA`` (pixel-area averaging, also antialiased) and an enlargement ``INTER_CUBIC``.
``test/core/test_preprocess.py`` checks that the embeddings of both pipelines agree
(cosine >= 0.995) on photo-like images of several sizes.

No torch here: the result is a NumPy ``float32`` batch that ``torch.from_numpy`` wraps
without a copy.

**Frame reuse.** Frames that did not change reuse the last embedding instead of running the
encoder. A robot standing at a stop, or a fixed camera, sends the same scene again and again with
only sensor noise on it. Before embedding, each frame is shrunk to a small grey thumbnail
(area averaging, which also averages the noise away) and compared with the thumbnail of the
last frame that was embedded: when the mean absolute difference is at most ``threshold``
grey levels and that embedding is younger than ``max_age_s``, it is reused, and the frame
costs a resize instead of a forward pass. A difference detector in front of the expensive
model is NoScope's idea (VLDB 2017); filtering camera frames by cheap pixel-level differences
is Reducto's (SIGCOMM 2020).

The comparison is against the last *embedded* frame, not the previous one, so a slow drift
(light fading, the camera creeping) adds up until it is embedded again.
"""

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
"""An HxWx3 RGB frame."""
Thumbnail = NDArray[np.float32]
"""A frame's small grey copy (:data:`THUMBNAIL_SIZE`) that frame reuse compares."""

OPENAI_MEAN = (0.48145466, 0.4578275, 0.40821073)
OPENAI_STD = (0.26862954, 0.26130258, 0.27577711)
RESIZE_MODES = ("shortest", "longest", "squash")
INTERPOLATIONS = ("bicubic", "bilinear", "random")


def limit_image_threads(threads: int) -> None:
    """Run OpenCV's work (decoding, resizing, thumbnails) on at most ``threads`` threads.

    OpenCV parallelises one call over a process-wide pool as large as the cores allow, whose
    workers spin after each call; the node gives the encoder ``threads`` and this keeps the
    image work within them (``doc/PERFORMANCE.md``, "Node on frames that did not change").
    """
    if threads < 1:
        raise ClipStateError(f"image threads {threads}: give at least 1")
    cv2.setNumThreads(threads)


@dataclass(frozen=True)
class PreprocessConfig:
    """How a model wants its input images prepared (open_clip's ``PreprocessCfg``).

    Attributes:
        size: Output ``(height, width)`` in pixels.
        mean: Per-channel RGB mean subtracted after scaling to [0, 1].
        std: Per-channel RGB standard deviation divided by after the mean.
        interpolation: ``bicubic`` or ``bilinear`` (open_clip's ``random`` means bicubic at
            inference).
        resize_mode: ``shortest`` (shortest side to size, centre crop), ``longest``
            (longest side to size, centre pad with ``fill_color``) or ``squash`` (resize to
            size, aspect ratio not kept).
        fill_color: Grey level of the padding in ``longest`` mode.
    """

    size: tuple[int, int] = (224, 224)
    mean: tuple[float, float, float] = OPENAI_MEAN
    std: tuple[float, float, float] = OPENAI_STD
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
        """Build from open_clip's preprocess dict (``model.visual.preprocess_cfg``).

        Args:
            cfg: Mapping with open_clip's keys ``size`` (int or ``(h, w)``), ``mean``,
                ``std``, ``interpolation``, ``resize_mode``, ``fill_color``; missing keys
                take open_clip's defaults.

        Returns:
            The equivalent :class:`PreprocessConfig`.
        """
        size = cfg.get("size", 224)
        fill_color = cfg.get("fill_color", 0)
        if not isinstance(fill_color, (int, float)):
            raise ValueError(f"preprocess fill_color {fill_color!r} must be a number")
        return cls(
            size=_size_pair(size),
            # Checked to be 3 values by __post_init__.
            mean=cast(tuple[float, float, float], _channel_values(cfg.get("mean", OPENAI_MEAN),
                                                                  "mean")),
            std=cast(tuple[float, float, float], _channel_values(cfg.get("std", OPENAI_STD),
                                                                 "std")),
            interpolation=str(cfg.get("interpolation", "bicubic")),
            resize_mode=str(cfg.get("resize_mode", "shortest")),
            fill_color=int(fill_color),
        )


def _size_pair(size: object) -> tuple[int, int]:
    """open_clip's ``size``: one int for a square, or ``(height, width)``."""
    if isinstance(size, int):
        return size, size
    if isinstance(size, (tuple, list)) and len(size) == 2 \
            and all(isinstance(side, int) for side in size):
        return int(size[0]), int(size[1])
    raise ValueError(f"preprocess size {size!r} must be an int or (height, width)")


def _channel_values(value: object, what: str) -> tuple[float, ...]:
    """open_clip's ``mean``/``std``: one number for every channel, or one per channel."""
    if isinstance(value, (int, float)):
        return (float(value),) * 3
    if isinstance(value, (tuple, list)) and all(isinstance(item, (int, float))
                                                for item in value):
        return tuple(float(item) for item in value)
    raise ValueError(f"preprocess {what} {value!r} must be numbers")


def resized_size(height: int, width: int, config: PreprocessConfig) -> tuple[int, int]:
    """The ``(height, width)`` an image is resized to before cropping or padding.

    Follows torchvision's ``Resize(int)`` for a square target in ``shortest`` mode (the long
    side is truncated, not rounded) and open_clip's ``ResizeKeepRatio`` otherwise.
    """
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
    """Resize with area averaging when shrinking, cubic (or linear) when enlarging."""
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
    """Centre crop to ``size``, padding with ``fill`` where the image is smaller (torchvision)."""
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
    """Check that ``image`` is an HxWx3 ``uint8`` RGB array and return it.

    Raises:
        ImageDecodeError: The array has another shape or dtype.
    """
    if not isinstance(image, np.ndarray) or image.dtype != np.uint8 or image.ndim != 3 \
            or image.shape[2] != 3 or image.shape[0] < 1 or image.shape[1] < 1:
        shape = getattr(image, "shape", None)
        dtype = getattr(image, "dtype", type(image).__name__)
        raise ImageDecodeError(f"image {index}: expected an HxWx3 uint8 RGB array, got "
                               f"shape {shape} dtype {dtype}; decode it with image_decode first")
    return image


def crop_resized(image: Image, config: PreprocessConfig) -> Image:
    """Resize and centre-crop (or pad) one image to ``config.size``, still ``uint8`` RGB.

    When the image shrinks and would then be cropped, the crop is cut in source pixels first
    and only that region is resized (a 16:9 frame then resizes 56 % of its pixels, about
    half the time); the region's bounds are rounded to whole source pixels, a shift of less
    than one output pixel's fraction ``1 / scale``.
    """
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
def _normalisation_table(mean: tuple[float, ...], std: tuple[float, ...]
                         ) -> NDArray[np.float32]:
    """``(3, 256)`` ``float32``: the normalised value of every grey level, per channel."""
    levels = np.arange(256, dtype=np.float64) / 255.0
    return np.stack([(levels - m) / s for m, s in zip(mean, std)]).astype(np.float32)


def preprocess_batch(images: Sequence[Image], config: PreprocessConfig
                     ) -> NDArray[np.float32]:
    """Turn RGB frames into the model's input batch.

    Normalisation is a per-channel look-up of the 256 grey levels, written straight into
    the channel-first output (no float copy of the HWC image, no transpose).

    Args:
        images: HxWx3 ``uint8`` RGB arrays, any sizes.
        config: The model's :class:`PreprocessConfig`.

    Returns:
        ``(B, 3, height, width)`` ``float32`` array, C-contiguous, normalised with the
        model's mean and std.

    Raises:
        ImageDecodeError: An image is not an HxWx3 ``uint8`` array.
    """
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
"""Mean absolute grey-level difference (0-255) up to which a frame counts as unchanged.

Above sensor noise (sigma 4 grey levels moves a 640x480 thumbnail by 0.12, sigma 8 by 0.23:
``test/core/test_frame_reuse.py``), below the smallest step between two frames of the demo
patrol (0.56): noise up to sigma 12 is reused, no frame of the demo patrol is."""
DEFAULT_REUSE_MAX_AGE_S = 10.0
"""An embedding is reused for at most this long; then the next frame is embedded anyway.

A guard against a change smaller than the threshold, not the way state changes are seen:
every state change of the fixture's renders moves the thumbnail by more than the threshold
(``test/core/test_frame_reuse.py``), so it is embedded on its first frame. The refresh costs
one forward pass per ``max_age_s`` on a static camera (``doc/PERFORMANCE.md``, "Node on frames
that did not change")."""


@dataclass(frozen=True)
class ReuseConfig:
    """When a frame may reuse the last embedding.

    Attributes:
        threshold: Largest mean absolute thumbnail difference (grey levels) of an unchanged
            frame; ``0`` turns reuse off.
        max_age_s: Longest an embedding is reused; ``0``: no limit.
    """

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
        """Whether any frame can be reused."""
        return self.threshold > 0


def thumbnail(image: Image) -> Thumbnail:
    """The grey ``THUMBNAIL_SIZE`` thumbnail (``float32``) frames are compared on.

    The grey frame (``cv2.COLOR_RGB2GRAY``, 8 bits) shrunk by area averaging
    (``cv2.INTER_AREA``). When the frame's sides are whole multiples of the thumbnail's
    (640x480, 1280x720, 1920x1080) that is each block's mean grey level, summed here in
    integers (:func:`block_means`): the same values to float32 rounding, and cheaper.
    """
    grey = np.asarray(cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY),
                      dtype=np.uint8)
    columns, rows = THUMBNAIL_SIZE
    height, width = grey.shape
    if height % rows or width % columns:
        return np.asarray(cv2.resize(grey.astype(np.float32), THUMBNAIL_SIZE,
                                     interpolation=cv2.INTER_AREA), dtype=np.float32)
    return block_means(grey, rows=rows, columns=columns)


def block_means(grey: NDArray[np.uint8], *, rows: int, columns: int) -> Thumbnail:
    """The mean of each of ``rows`` x ``columns`` equal blocks of ``grey`` (``float32``).

    Args:
        grey: An HxW ``uint8`` image, H a multiple of ``rows`` and W of ``columns``.
        rows: Blocks down.
        columns: Blocks across.
    """
    height, width = grey.shape
    block_height, block_width = height // rows, width // columns
    runs = cv2.reduce(np.ascontiguousarray(grey).reshape(height * columns, block_width), 1,
                      cv2.REDUCE_SUM, dtype=cv2.CV_32S)  # each row's run across one block
    sums = np.asarray(runs).reshape(rows, block_height, columns).sum(axis=1, dtype=np.int64)
    return (sums / (block_height * block_width)).astype(np.float32)


class FrameReuse:
    """One camera's last embedded frame, and whether the next frame may reuse it.

    Args:
        config: The threshold and maximum age.
    """

    def __init__(self, config: ReuseConfig | None = None):
        self.config = config or ReuseConfig()
        self._thumbnail: Thumbnail | None = None
        self._embedding: NDArray[np.float32] | None = None
        self._embedded_at = 0.0

    def lookup(self, image: Image, *, now_s: float
               ) -> tuple[NDArray[np.float32] | None, Thumbnail | None]:
        """The embedding ``image`` may reuse (``None``: embed it) and its thumbnail.

        Args:
            image: The decoded HxWx3 ``uint8`` frame.
            now_s: The frame's time (seconds, any monotonic clock).

        Returns:
            ``(embedding or None, thumbnail or None)``; hand the thumbnail to
            :meth:`remember` after embedding (``None`` while reuse is off).
        """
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

    def forget(self) -> None:
        """Drop the last frame (the next one is embedded), e.g. after a model change."""
        self._thumbnail = self._embedding = None
