"""Several cameras in one node: their names, and their newest frames embedded in one pass.

The ROS-free part of the node's ``image_topics`` parameter
(``ros/state_recognizer_node.py``):

* :func:`parse_camera_topics` turns the parameter's entries into :class:`CameraTopic` s. An
  entry is ``camera:topic`` (the camera named explicitly) or just ``topic``; then the camera
  is the topic's first segment (``/front/image_raw`` is ``front``, ``image`` is ``image``).
  Camera names become topic tokens (``<state_prefix>/<camera>/<name>``), so they must be
  letters, digits and ``_``, starting with a letter, and distinct.
* :class:`CameraBatchPipeline` decodes the newest message of each camera, sets aside the
  ones that do not decode (per camera: one camera's malformed frame never touches another's
  frame or filters), embeds the rest in one forward pass (``embed_images``) and scores each
  camera's row with :func:`score_camera_embeddings` (that is
  :func:`~clip_state_recognition.usecases.scoring.score_embeddings` through the camera's own
  stability filters, so a camera's states are those a single-camera node would publish on
  the same frames), with bank swaps and stability reconfiguration between two batches, as
  :class:`~clip_state_recognition.usecases.scoring.FramePipeline` does for one camera.
"""

from __future__ import annotations

import re
import threading
import time
from collections.abc import Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedders import ImageEmbedder
from clip_state_recognition.core.frame_reuse import FrameReuse, ReuseConfig
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.core.stability import StabilityConfig, StateFilterBank
from clip_state_recognition.errors import ClipStateError, ImageDecodeError
from clip_state_recognition.usecases.scoring import (
    ProcessedFrame,
    ScoredFrame,
    ScoringBank,
    score_embeddings,
)

CAMERA_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")
"""What a camera name may be: one topic token."""


@dataclass(frozen=True)
class CameraTopic:
    """One camera of a multi-camera node.

    Attributes:
        camera: Its short name (the token in ``<state_prefix>/<camera>/<name>``).
        topic: Its image topic, as given (the node resolves relative names).
    """

    camera: str
    topic: str


def camera_name_of(topic: str) -> str:
    """The camera name derived from a topic: its first segment (``/front/image`` -> front)."""
    segments = [segment for segment in topic.strip().lstrip("~").split("/") if segment]
    return segments[0] if segments else ""


def parse_camera_topics(entries: Sequence[str], *, parameter: str = "image_topics"
                        ) -> tuple[CameraTopic, ...]:
    """The cameras of the ``image_topics`` parameter, in the order given.

    Args:
        entries: ``camera:topic`` or ``topic`` strings (see the module docstring).
        parameter: The parameter's name, for error messages.

    Returns:
        One :class:`CameraTopic` per entry; empty when ``entries`` is.

    Raises:
        ClipStateError: An entry has no topic, a camera name is not a topic token, or two
            entries share a camera name or a topic; the message names the entry and the fix.
    """
    cameras: list[CameraTopic] = []
    for entry in entries:
        text = str(entry).strip()
        name, separator, topic = text.partition(":")
        if not separator:
            name, topic = camera_name_of(text), text
        name, topic = name.strip(), topic.strip()
        if not topic:
            raise ClipStateError(f"{parameter} entry '{entry}' names no topic; write "
                                 "'camera:/topic' or '/topic'")
        if not CAMERA_NAME.fullmatch(name):
            raise ClipStateError(
                f"{parameter} entry '{entry}': camera name '{name}' is not a topic token "
                "(letters, digits and _, starting with a letter); name it explicitly as "
                "'camera:/topic'")
        for other in cameras:
            if other.camera == name:
                raise ClipStateError(
                    f"{parameter}: entries '{other.topic}' and '{topic}' are both camera "
                    f"'{name}'; name them apart as 'left:{other.topic}', 'right:{topic}'")
            if other.topic == topic:
                raise ClipStateError(f"{parameter}: topic '{topic}' is listed twice "
                                     f"(cameras '{other.camera}' and '{name}'); list it once")
        cameras.append(CameraTopic(camera=name, topic=topic))
    return tuple(cameras)


def score_camera_embeddings(cameras: Sequence[str], embeddings: np.ndarray, *,
                            bank: ScoringBank, filters: Mapping[str, StateFilterBank]
                            ) -> dict[str, ScoredFrame]:
    """Score row ``i`` of ``embeddings`` as camera ``cameras[i]``'s frame, through its filters.

    Raises:
        KeyError: A camera has no filters.
    """
    scored: dict[str, ScoredFrame] = {}
    for camera, row in zip(cameras, np.asarray(embeddings)):
        scored[camera], = score_embeddings(row[np.newaxis, :], bank=bank,
                                           filters=filters[camera])
    return scored


@dataclass
class CameraBatch:
    """The outcome of one batch: what each camera's newest message became.

    Attributes:
        processed: Camera name to its processed frame (``embed_s`` is the whole batch's
            forward pass, shared by its frames).
        bad: Camera name to why its message could not be decoded (nothing else changed for
            that camera).
        embed_s: Time of the one forward pass.
    """

    processed: dict[str, ProcessedFrame] = field(default_factory=dict)
    bad: dict[str, ImageDecodeError] = field(default_factory=dict)
    embed_s: float = 0.0


class CameraBatchPipeline:
    """Decode the newest frame of each camera, embed them together, score per camera.

    Args:
        embedder: The image embedder (its ``embed_images`` takes a batch in one pass).
        bank: The recognizers to score.
        cameras: The camera names; each gets its own :class:`StateFilterBank`.
        reuse: When a camera's unchanged frame reuses its last embedding (default: on).
    """

    def __init__(self, embedder: ImageEmbedder, bank: RecognizerBank, *,
                 cameras: Sequence[str], reuse: ReuseConfig | None = None):
        self._embedder = embedder
        self._bank = bank
        self._filters = {camera: StateFilterBank() for camera in cameras}
        self._reuse = {camera: FrameReuse(reuse) for camera in cameras}
        self._lock = threading.Lock()

    def configure_reuse(self, config: ReuseConfig) -> None:
        """Change when frames reuse their camera's last embedding."""
        with self._lock:
            self._reuse = {camera: FrameReuse(config) for camera in self._reuse}

    @property
    def bank(self) -> RecognizerBank:
        """The bank the next batch is scored with."""
        return self._bank

    def configure_stability(self, default: StabilityConfig,
                            overrides: Mapping[str, StabilityConfig] | None = None) -> None:
        """Set every camera's filter settings, between two batches (under the lock)."""
        with self._lock:
            for filters in self._filters.values():
                filters.configure(default, overrides)

    def swap_bank(self, bank: RecognizerBank) -> None:
        """Score later batches with ``bank``; filters of recognizers no longer there go."""
        with self._lock:
            self._bank = bank
            for filters in self._filters.values():
                filters.keep_only(bank.names)

    def process(self, messages: Mapping[str, Any], *,
                sources: Mapping[str, str] | None = None) -> CameraBatch:
        """Decode, embed (one pass) and score the newest message of each camera.

        Args:
            messages: Camera name to its newest Image or CompressedImage message.
            sources: Camera name to its topic, named in decode errors.

        Returns:
            The :class:`CameraBatch`: processed frames and, apart, the undecodable ones.
        """
        batch = CameraBatch()
        images: dict[str, np.ndarray] = {}
        decode_s: dict[str, float] = {}
        for camera, message in messages.items():
            started = time.perf_counter()
            try:
                images[camera] = decode_image_message(
                    message, source=(sources or {}).get(camera))
            except ImageDecodeError as error:
                batch.bad[camera] = error
                continue
            decode_s[camera] = time.perf_counter() - started
        if not images:
            return batch
        cameras = list(images)
        started = time.perf_counter()
        reuse, now = self._reuse, time.monotonic()
        kept: dict[str, np.ndarray] = {}
        thumbnails: dict[str, np.ndarray | None] = {}
        for camera in cameras:
            found, thumbnails[camera] = reuse[camera].lookup(images[camera], now_s=now)
            if found is not None:
                kept[camera] = found
        fresh = [camera for camera in cameras if camera not in kept]
        if fresh:
            rows = self._embedder.embed_images([images[camera] for camera in fresh])
            for camera, row in zip(fresh, rows):
                reuse[camera].remember(thumbnails[camera], row, now_s=now)
                kept[camera] = row
        embeddings = np.stack([kept[camera] for camera in cameras])
        embedded = time.perf_counter()
        with self._lock:
            scored = score_camera_embeddings(cameras, embeddings, bank=self._bank,
                                             filters=self._filters)
        finished = time.perf_counter()
        batch.embed_s = embedded - started
        score_s = (finished - embedded) / len(scored)
        for camera, frame in scored.items():
            image = images[camera]
            batch.processed[camera] = ProcessedFrame(
                results=frame.results, states=frame.states, views=frame.views,
                decode_s=decode_s[camera],
                embed_s=batch.embed_s, score_s=score_s,
                shape=(int(image.shape[0]), int(image.shape[1])), reused=camera not in fresh)
        return batch
