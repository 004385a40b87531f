"""Frames that did not change reuse the last embedding instead of running the encoder.

A robot standing at a stop, or a fixed camera, sends the same scene again and again with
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

from dataclasses import dataclass

import cv2
import numpy as np

from clip_state_recognition.errors import ClipStateError

THUMBNAIL_SIZE = (32, 24)
"""(width, height) of the grey thumbnail frames are compared on."""
DEFAULT_THRESHOLD = 0.4
"""Mean absolute grey-level difference (0-255) up to which a frame counts as unchanged.

Measured on 640x480 frames (``test/core/test_frame_reuse.py`` checks the first two): sensor
noise of sigma 4 grey levels moves the thumbnail by 0.12 (sigma 8: 0.23); the smallest step
between two frames of the demo patrol (4 frames per second, the robot turning or driving)
is 0.56, the median 3.9; a dark block over a tenth of the view 6.2. At 0.4 noise up to
sigma 12 is reused and no frame of the demo patrol is."""
DEFAULT_MAX_AGE_S = 2.0
"""An embedding is reused for at most this long; then the next frame is embedded anyway."""


@dataclass(frozen=True)
class ReuseConfig:
    """When a frame may reuse the last embedding.

    Attributes:
        threshold: Largest mean absolute thumbnail difference (grey levels) of an unchanged
            frame; ``0`` turns reuse off.
        max_age_s: Longest an embedding is reused; ``0``: no limit.
    """

    threshold: float = DEFAULT_THRESHOLD
    max_age_s: float = DEFAULT_MAX_AGE_S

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


def thumbnail(image: np.ndarray) -> np.ndarray:
    """The grey ``THUMBNAIL_SIZE`` thumbnail (``float32``) frames are compared on.

    The grey frame (``cv2.COLOR_RGB2GRAY``, 8 bits) shrunk by area averaging
    (``cv2.INTER_AREA``). When the frame's sides are whole multiples of the thumbnail's
    (640x480, 1280x720, 1920x1080) that is each block's mean grey level, summed here in
    integers: the same values to float32 rounding, at 1920x1080 about a third of the cost of
    ``cv2.resize`` on a float32 frame (``test/core/test_frame_reuse.py`` checks both).
    """
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY)
    columns, rows = THUMBNAIL_SIZE
    height, width = grey.shape
    if height % rows or width % columns:
        return cv2.resize(grey.astype(np.float32), THUMBNAIL_SIZE, interpolation=cv2.INTER_AREA)
    return block_means(grey, rows=rows, columns=columns)


def block_means(grey: np.ndarray, *, rows: int, columns: int) -> np.ndarray:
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
    sums = runs.reshape(rows, block_height, columns).sum(axis=1, dtype=np.int64)
    return (sums / (block_height * block_width)).astype(np.float32)


class FrameReuse:
    """One camera's last embedded frame, and whether the next frame may reuse it.

    Args:
        config: The threshold and maximum age.
    """

    def __init__(self, config: ReuseConfig | None = None):
        self.config = config or ReuseConfig()
        self._thumbnail: np.ndarray | None = None
        self._embedding: np.ndarray | None = None
        self._embedded_at = 0.0

    def lookup(self, image: np.ndarray, *, now_s: float) -> tuple[np.ndarray | None,
                                                                  np.ndarray | None]:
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

    def remember(self, small: np.ndarray | None, embedding: np.ndarray, *, now_s: float) -> None:
        """Keep a freshly embedded frame's thumbnail and embedding (no-op while off)."""
        if small is None:
            return
        self._thumbnail, self._embedding, self._embedded_at = small, embedding, now_s

    def forget(self) -> None:
        """Drop the last frame (the next one is embedded), e.g. after a model change."""
        self._thumbnail = self._embedding = None
