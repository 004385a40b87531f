"""From an image message to every recognizer's state: decode, embed once, score, stabilise.

The ROS-free middle of the live node; :func:`score_embeddings` scores live and offline."""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from pathlib import Path
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.bank import (RecognizerBank, StabilityConfig, StateFilterBank,
                                              StateResult, ViewState)
from clip_state_recognition.core.embedders import ImageEmbedder
from clip_state_recognition.core.encoders.parity import DecisionScorer
from clip_state_recognition.core.preprocess import FrameReuse, Image, ReuseConfig, Thumbnail
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.errors import ImageDecodeError

StateEntry = dict[str, bool | float | None]


class ScoringBank(DecisionScorer, Protocol):
    """The parts of ``RecognizerBank`` scoring uses."""

    @property
    def gated(self) -> tuple[bool, ...]:
        """Per recognizer, whether it has a view gate."""

    def evaluate_gated(self, embeddings: ArrayLike
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """``(B, R)`` scores and gate margins (NaN: no gate) of ``(B, D)`` embeddings."""


@dataclass(frozen=True)
class ScoredFrame:
    """Every recognizer's decision on one frame, and the state to publish (``None``: not yet)."""

    results: tuple[StateResult, ...]
    states: tuple[bool | None, ...]
    views: tuple[ViewState, ...]


def score_embeddings(embeddings: ArrayLike, *, bank: ScoringBank, filters: StateFilterBank,
                     times_s: Sequence[float] | None = None) -> list[ScoredFrame]:
    """Score ``(B, D)`` frame embeddings, oldest first, and stabilise their states frame by
    frame through ``filters``; ``times_s`` (default: now) are the frames' in-view times."""
    names = tuple(bank.names)
    thresholds = np.asarray(bank.thresholds, dtype=np.float64)
    scores, gate_margins = (np.asarray(values, dtype=np.float64)
                            for values in bank.evaluate_gated(embeddings))
    if times_s is None:
        times_s = [time.monotonic()] * scores.shape[0]
    frames: list[ScoredFrame] = []
    for row, gate_row, time_s in zip(scores, gate_margins, times_s):
        results = tuple(
            StateResult(name=name, state=bool(score > threshold), score=float(score),
                        threshold=float(threshold), margin=float(score - threshold))
            for name, score, threshold in zip(names, row, thresholds))
        decided = [filters.update_in_view(result.name, result.margin,
                                          gate_margin=float(gate_margin), time_s=float(time_s))
                   for result, gate_margin in zip(results, gate_row)]
        frames.append(ScoredFrame(results=results, states=tuple(state for state, _ in decided),
                                  views=tuple(view for _, view in decided)))
    return frames


class RateLimiter:
    """At most ``max_rate_hz`` processed frames per second (``0``: no limit)."""

    def __init__(self, max_rate_hz: float = 0.0):
        self.max_rate_hz = max_rate_hz
        self._last_start: float | None = None

    def delay(self, now: float) -> float:
        """Seconds to wait before the next frame may start processing."""
        if self.max_rate_hz <= 0 or self._last_start is None:
            return 0.0
        return max(0.0, self._last_start + 1.0 / self.max_rate_hz - now)

    def started(self, now: float) -> None:
        """Record that a frame starts processing at ``now``."""
        self._last_start = now


@dataclass(frozen=True)
class ProcessedFrame:
    """One frame's :class:`ScoredFrame` fields, times and shape; ``reused``: its embedding."""

    results: tuple[StateResult, ...]
    states: tuple[bool | None, ...]
    views: tuple[ViewState, ...]
    decode_s: float
    embed_s: float
    score_s: float
    shape: tuple[int, int]
    reused: bool = False

    @property
    def compute_s(self) -> float:
        """Decode + embed + score time."""
        return self.decode_s + self.embed_s + self.score_s


@dataclass
class FrameBatch:
    """Per camera, its processed frame or (``bad``) why its message did not decode."""

    processed: dict[str, ProcessedFrame] = field(default_factory=dict)
    bad: dict[str, ImageDecodeError] = field(default_factory=dict)


class FramePipeline:
    """Decode each camera's newest frame, embed them in one pass and score them with per-camera
    stability filters and frame reuse; swaps and stability changes land between batches."""

    def __init__(self, embedder: ImageEmbedder, bank: RecognizerBank, *,
                 cameras: Sequence[str] = ("",), reuse: ReuseConfig | None = None):
        self._embedder = embedder
        self._bank = bank
        self.filters = {camera: StateFilterBank() for camera in cameras}
        """Camera name to its stability filters (read only)."""
        self._reuse = {camera: FrameReuse(reuse) for camera in cameras}
        self._lock = threading.Lock()

    @property
    def bank(self) -> RecognizerBank:
        """The bank the next batch is scored with."""
        return self._bank

    def configure_reuse(self, config: ReuseConfig) -> None:
        """Change when frames reuse their camera's last embedding (the next one is embedded)."""
        with self._lock:
            self._reuse = {camera: FrameReuse(config) for camera in self._reuse}

    def configure_stability(self, default: StabilityConfig,
                            overrides: Mapping[str, StabilityConfig] | None = None) -> None:
        """Set every camera's filter settings, between two batches (under the lock)."""
        with self._lock:
            for filters in self.filters.values():
                filters.configure(default, overrides)

    def swap_embedder(self, embedder: ImageEmbedder) -> None:
        """Embed later batches with ``embedder``; no frame reuses the old one's embeddings."""
        with self._lock:
            self._embedder = embedder
            self._reuse = {camera: FrameReuse(reuse.config)
                           for camera, reuse in self._reuse.items()}

    def swap_bank(self, bank: RecognizerBank) -> None:
        """Score later batches with ``bank``; filters of recognizers no longer there go."""
        with self._lock:
            self._bank = bank
            for filters in self.filters.values():
                filters.keep_only(bank.names)

    def process(self, messages: Mapping[str, object], *,
                sources: Mapping[str, str] | None = None) -> FrameBatch:
        """Decode, embed and score each camera's newest message (``sources``: camera topics)."""
        batch = FrameBatch()
        images: dict[str, Image] = {}
        decode_s: dict[str, float] = {}
        for camera, message in messages.items():
            started = time.perf_counter()
            try:
                images[camera] = decode_image_message(message, source=(sources or {}).get(camera))
            except ImageDecodeError as error:
                batch.bad[camera] = error
                continue
            decode_s[camera] = time.perf_counter() - started
        batch.processed = self.process_images(images, decode_s=decode_s)
        return batch

    def process_images(self, images: Mapping[str, Image], *,
                       decode_s: Mapping[str, float] | None = None) -> dict[str, ProcessedFrame]:
        """Embed decoded frames (camera name to HxWx3 RGB) in one pass and score each."""
        if not images:
            return {}
        cameras = list(images)
        started = time.perf_counter()
        reuse, now = self._reuse, time.monotonic()
        embeddings: dict[str, NDArray[np.float32]] = {}
        thumbnails: dict[str, Thumbnail | None] = {}
        for camera in cameras:
            found, thumbnails[camera] = reuse[camera].lookup(images[camera], now_s=now)
            if found is not None:
                embeddings[camera] = found
        fresh = [camera for camera in cameras if camera not in embeddings]
        if fresh:
            rows = self._embedder.embed_images([images[camera] for camera in fresh])
            for camera, row in zip(fresh, rows):
                reuse[camera].remember(thumbnails[camera], row, now_s=now)
                embeddings[camera] = row
        embedded = time.perf_counter()
        with self._lock:
            scored = {camera: score_embeddings(np.asarray(embeddings[camera])[np.newaxis, :],
                                               bank=self._bank, filters=self.filters[camera])[0]
                      for camera in cameras}
        score_s = (time.perf_counter() - embedded) / len(cameras)
        return {camera: ProcessedFrame(
            results=frame.results, states=frame.states, views=frame.views,
            decode_s=(decode_s or {}).get(camera, 0.0), embed_s=embedded - started,
            score_s=score_s, shape=(int(images[camera].shape[0]), int(images[camera].shape[1])),
            reused=camera not in fresh) for camera, frame in scored.items()}


def results_table(results: Sequence[StateResult], states: Sequence[bool | None],
                  views: Sequence[ViewState] | None = None, *, now_s: float | None = None
                  ) -> dict[str, StateEntry]:
    """Every recognizer's decision as plain data (the ``~/recognize`` answer); with ``views``
    also ``in_view``, ``in_view_age_s`` (at ``now_s``, default now) and ``gate_margin``."""
    table: dict[str, StateEntry] = {}
    now = time.monotonic() if now_s is None else now_s
    for index, (result, state) in enumerate(zip(results, states)):
        entry: StateEntry = {"state": None if state is None else bool(state),
                                 "raw_state": result.state, "score": result.score,
                                 "threshold": result.threshold, "margin": result.margin}
        if views is not None:
            view = views[index]
            entry.update(in_view=view.in_view, in_view_age_s=view.age_s(now),
                         gate_margin=view.gate_margin)
        table[result.name] = entry
    return table


def resolve_recognizer_paths(values: Sequence[str], *, share_dir: Path | None = None
                             ) -> list[Path]:
    """The ``recognizers`` parameter's paths; a relative one missing here is ``share_dir``'s."""
    paths: list[Path] = []
    for value in values:
        path = Path(str(value)).expanduser()
        if not path.is_absolute() and not path.exists() and share_dir is not None \
                and (share_dir / path).exists():
            path = share_dir / path
        paths.append(path)
    return paths
