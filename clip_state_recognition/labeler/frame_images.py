"""JPEG frames and thumbnails of a bag for the page, decoded on demand and cached."""

from __future__ import annotations

import threading
from collections import OrderedDict

import cv2

from clip_state_recognition.errors import ClipStateError, LabelRequestError
from clip_state_recognition.labeler.sources import BagFrames, jpeg_bytes, read_frame_rgb

THUMBNAIL_WIDTH = 160
THUMBNAIL_QUALITY = 75
FRAME_QUALITY = 90
THUMBNAIL_CACHE = 4096
FRAME_CACHE = 64


class FrameImages:
    """Thumbnails and full frames of :class:`BagFrames` as JPEG bytes (thread-safe)."""

    def __init__(self, frames: BagFrames):
        self.frames = frames
        self._lock = threading.Lock()
        self._thumbnails: OrderedDict[int, bytes] = OrderedDict()
        self._full: OrderedDict[int, bytes] = OrderedDict()

    def check_index(self, index: int) -> None:
        """Raise a 404 :class:`LabelRequestError` unless ``index`` is a frame."""
        if not 0 <= index < self.frames.count:
            raise LabelRequestError(f"frame {index} does not exist: the bag has "
                                    f"{self.frames.count} frames on '{self.frames.topic}' "
                                    f"(0 to {self.frames.count - 1})", status=404)

    def _encode(self, index: int, *, thumbnail: bool) -> bytes:
        try:
            rgb = read_frame_rgb(self.frames, index)
        except ClipStateError as err:
            raise LabelRequestError(f"frame {index} cannot be shown: {err}", status=422) from err
        if not thumbnail:
            return jpeg_bytes(rgb, quality=FRAME_QUALITY)
        height, width = rgb.shape[:2]
        size = (THUMBNAIL_WIDTH, max(1, round(height * THUMBNAIL_WIDTH / width)))
        small = cv2.resize(rgb, size, interpolation=cv2.INTER_AREA)
        return jpeg_bytes(small, quality=THUMBNAIL_QUALITY)

    def _cached(self, cache: OrderedDict[int, bytes], limit: int, index: int, *,
                thumbnail: bool) -> bytes:
        self.check_index(index)
        with self._lock:
            if index in cache:
                cache.move_to_end(index)
                return cache[index]
        data = self._encode(index, thumbnail=thumbnail)
        with self._lock:
            cache[index] = data
            while len(cache) > limit:
                cache.popitem(last=False)
            return data

    def thumbnail(self, index: int) -> bytes:
        """Frame ``index`` as a JPEG :data:`THUMBNAIL_WIDTH` pixels wide."""
        return self._cached(self._thumbnails, THUMBNAIL_CACHE, index, thumbnail=True)

    def full(self, index: int) -> bytes:
        """Frame ``index`` as a JPEG at the bag's resolution."""
        return self._cached(self._full, FRAME_CACHE, index, thumbnail=False)
