"""From an image message to every recognizer's state: decode, embed once, score, stabilise.

The ROS-free middle of the live node (``ros/state_recognizer_node.py``):

* :func:`score_embeddings` is the one scoring step, live and offline: every recognizer of a
  :class:`~clip_state_recognition.core.bank.RecognizerBank` scored on a batch of frame
  embeddings with one matrix product, then each frame's margins passed, in order, through
  the recognizers' stability filters (:mod:`~clip_state_recognition.core.stability`), behind
  each recognizer's view gate (:mod:`~clip_state_recognition.core.view_gate`: out of view,
  the filter is not fed and the state holds). Fed one frame at a time or in batches, it
  publishes the same states.
* :class:`FramePipeline` decodes a message with the shared decoder, embeds it once and calls
  :func:`score_embeddings` (the node's path); ``clip-state evaluate --bag``
  (:mod:`~clip_state_recognition.usecases.bag_evaluation`) calls it on batches.
* :class:`RateLimiter` spaces processed frames to at most ``max_rate_hz``.

Nothing here imports ROS; the node only subscribes, publishes and reports.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from clip_state_recognition.core.bank import RecognizerBank, StateResult
from clip_state_recognition.core.embedders import ImageEmbedder
from clip_state_recognition.core.frame_reuse import FrameReuse, ReuseConfig
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.core.stability import StabilityConfig, StateFilterBank
from clip_state_recognition.core.view_gate import ViewState

class ScoringBank(Protocol):
    """The parts of ``RecognizerBank`` scoring uses."""

    @property
    def names(self) -> tuple[str, ...]:
        """Recognizer names in score order."""

    @property
    def thresholds(self) -> np.ndarray:
        """The ``(R,)`` thresholds."""

    @property
    def gated(self) -> tuple[bool, ...]:
        """Per recognizer, whether it has a view gate."""

    def evaluate_batch(self, embeddings: np.ndarray) -> np.ndarray:
        """``(B, R)`` scores of ``(B, D)`` embeddings."""

    def evaluate_gated(self, embeddings: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(B, R)`` scores and ``(B, R)`` gate margins (NaN: no gate) of ``(B, D)``
        embeddings."""


@dataclass(frozen=True)
class ScoredFrame:
    """Every recognizer's decision on one frame, before and after stability filtering.

    Attributes:
        results: Per recognizer, the per-frame decision (``score > threshold``), in bank
            order.
        states: Per recognizer, the state to publish after its view gate and stability
            filter: out of view, the last in-view state; ``None`` if never in view.
        views: Per recognizer, whether its object is in view and when it last was.
    """

    results: tuple[StateResult, ...]
    states: tuple[bool | None, ...]
    views: tuple[ViewState, ...]


def score_embeddings(embeddings: np.ndarray, *, bank: ScoringBank,
                     filters: StateFilterBank, times_s: Sequence[float] | None = None
                     ) -> list[ScoredFrame]:
    """Score frames and stabilise their states, in frame order: the live and offline step.

    Args:
        embeddings: ``(B, D)`` L2-normalised frame embeddings, oldest first (a single frame
            is a ``(1, D)`` batch).
        bank: The recognizers (and their view gates), stacked.
        filters: The stability filters; updated frame by frame, so calling this once with
            ``B`` frames or ``B`` times with one frame each gives the same states.
        times_s: Each frame's time in seconds (the node: its monotonic clock; a bag: the
            bag time), recorded as a recognizer's last in-view time; default: now.

    Returns:
        One :class:`ScoredFrame` per row of ``embeddings``.
    """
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
        frames.append(ScoredFrame(results=results,
                                  states=tuple(state for state, _ in decided),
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
    """The outcome of one frame.

    Attributes:
        results: Every recognizer's per-frame decision, in bank order.
        states: The published states after the view gate and stability filtering, in the
            same order (``None``: never in view since start-up).
        views: Per recognizer, whether its object is in view and when it last was.
        decode_s: Time spent decoding the message.
        embed_s: Time spent in the image encoder.
        score_s: Time spent scoring every recognizer and filtering.
        shape: ``(height, width)`` of the decoded frame.
        reused: The frame had not changed since the last embedded one, whose embedding it
            reused (``core/frame_reuse.py``); ``embed_s`` is then the comparison's time.
    """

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


class FramePipeline:
    """Decode, embed once, score every recognizer, stabilise (thread-safe bank swaps).

    Args:
        embedder: The image embedder (``ClipEmbedder``).
        bank: The recognizers to score.
        filters: One stability filter per recognizer name.
        reuse: When an unchanged frame reuses the last embedding (default: on).
    """

    def __init__(self, embedder: ImageEmbedder, bank: RecognizerBank, *,
                 filters: StateFilterBank | None = None, reuse: ReuseConfig | None = None):
        self._embedder = embedder
        self._bank = bank
        self._filters = filters or StateFilterBank()
        self._reuse = FrameReuse(reuse)
        self._lock = threading.Lock()

    def configure_reuse(self, config: ReuseConfig) -> None:
        """Change when frames reuse the last embedding (the next frame is embedded)."""
        with self._lock:
            self._reuse = FrameReuse(config)

    @property
    def bank(self) -> RecognizerBank:
        """The bank the next frame is scored with."""
        return self._bank

    @property
    def filters(self) -> StateFilterBank:
        """The stability filters; read them only: change them with :meth:`configure_stability`."""
        return self._filters

    def configure_stability(self, default: StabilityConfig,
                            overrides: Mapping[str, StabilityConfig] | None = None) -> None:
        """Set the filters' default and per-recognizer settings, between two frames.

        Takes the pipeline's lock, so a frame being scored (which may add the filter of a
        newly loaded recognizer) never sees the filters half reconfigured.
        """
        with self._lock:
            self._filters.configure(default, overrides)

    def swap_bank(self, bank: RecognizerBank) -> None:
        """Score later frames with ``bank``; filters of recognizers no longer there go."""
        with self._lock:
            self._bank = bank
            self._filters.keep_only(bank.names)

    def decode(self, message: Any, *, source: str | None = None) -> np.ndarray:
        """Decode an Image or CompressedImage to HxWx3 RGB (``ImageFieldError`` if bad)."""
        return decode_image_message(message, source=source)

    def process_image(self, image: np.ndarray, *, decode_s: float = 0.0) -> ProcessedFrame:
        """Embed one decoded frame and decide every recognizer's state."""
        started = time.perf_counter()
        reuse = self._reuse
        embedding, small = reuse.lookup(image, now_s=time.monotonic())
        reused = embedding is not None
        if embedding is None:
            embedding = self._embedder.embed_image(image)
            reuse.remember(small, embedding, now_s=time.monotonic())
        embedded = time.perf_counter()
        with self._lock:
            scored_frame, = score_embeddings(np.asarray(embedding)[np.newaxis, :],
                                             bank=self._bank, filters=self._filters)
        scored = time.perf_counter()
        return ProcessedFrame(results=scored_frame.results, states=scored_frame.states,
                              views=scored_frame.views, decode_s=decode_s,
                              embed_s=embedded - started, score_s=scored - embedded,
                              shape=(int(image.shape[0]), int(image.shape[1])),
                              reused=reused)

    def process(self, message: Any, *, source: str | None = None) -> ProcessedFrame:
        """Decode, embed and score one message.

        Raises:
            ImageFieldError: The message cannot be decoded (nothing else has changed).
        """
        started = time.perf_counter()
        image = self.decode(message, source=source)
        return self.process_image(image, decode_s=time.perf_counter() - started)


def results_table(results: Sequence[StateResult], states: Sequence[bool | None],
                  views: Sequence[ViewState] | None = None, *, now_s: float | None = None
                  ) -> dict[str, Any]:
    """Every recognizer's decision as plain data (for the ``~/recognize`` answer).

    ``state`` is ``None`` for an object never in view; with ``views``, each entry also says
    ``in_view``, ``in_view_age_s`` (seconds since the last in-view frame at ``now_s``,
    default now; ``None`` if never) and ``gate_margin`` (``None`` without a gate).
    """
    table: dict[str, Any] = {}
    now = time.monotonic() if now_s is None else now_s
    for index, (result, state) in enumerate(zip(results, states)):
        entry: dict[str, Any] = {"state": None if state is None else bool(state),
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
    """Turn the ``recognizers`` parameter's entries into paths.

    ``~`` is expanded; a relative path is taken from the working directory when it exists
    there, else from ``share_dir`` (the package's installed share folder) when it exists
    there; otherwise it is kept as given, for the loader to report as missing.
    """
    paths: list[Path] = []
    for value in values:
        path = Path(str(value)).expanduser()
        if not path.is_absolute() and not path.exists() and share_dir is not None \
                and (share_dir / path).exists():
            path = share_dir / path
        paths.append(path)
    return paths
