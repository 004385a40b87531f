"""What the labeler takes from the rest of the package, in one place.

Bags (:mod:`~clip_state_recognition.bags.bag_files`), the node's decoder
(:mod:`~clip_state_recognition.core.image_decode`), ground truth
(:mod:`~clip_state_recognition.bags.labels`) and the scoring of ``clip-state evaluate --bag``
(:mod:`~clip_state_recognition.usecases.bag_evaluation`): every name the labeler uses from
them is imported here, so a rename elsewhere is re-pointed in this file alone.
"""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from clip_state_recognition.bags.bag_files import (
    choose_image_topic,
    iter_image_messages,
    iter_raw_image_messages,
    read_bag_info,
)
from clip_state_recognition.bags.image_encode import encode_compressed_fields
from clip_state_recognition.bags.labels import (
    GroundTruth,
    Interval,
    StateTruth,
    format_labels,
    load_labels,
    parse_labels,
    save_labels,
)
from clip_state_recognition.core.bank import RecognizerBank, TextEmbedder
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.errors import BagError
from clip_state_recognition.usecases.bag_evaluation import ImageEmbedder, decide_frames

if TYPE_CHECKING:
    from clip_state_recognition.core.recognizer_file import Recognizer


class Embedder(ImageEmbedder, TextEmbedder, Protocol):
    """A CLIP model that embeds frames and prompts (e.g. ``ClipEmbedder``)."""

__all__ = [
    "BagFrames", "Embedder", "GroundTruth", "Interval", "RecognizerTrack", "StateTruth",
    "format_labels", "index_bag_frames", "jpeg_bytes", "load_labels", "parse_labels",
    "read_frame_rgb", "recognizer_tracks", "save_labels",
]


@dataclass(frozen=True)
class BagFrames:
    """The image frames of one topic of a bag, in receive-time order.

    Attributes:
        bag: The bag folder (or storage file).
        topic: The image topic the frames come from.
        start_ns: The bag's start (receive time of its first message, ns): second zero of
            the labels the labeler writes.
        bag_times_ns: Receive time of each frame (ns), non-decreasing.
    """

    bag: Path
    topic: str
    start_ns: int
    bag_times_ns: tuple[int, ...]

    @property
    def count(self) -> int:
        """Number of frames."""
        return len(self.bag_times_ns)

    def occurrence(self, index: int) -> int:
        """How many earlier frames share frame ``index``'s receive time."""
        return index - bisect.bisect_left(self.bag_times_ns, self.bag_times_ns[index], hi=index)


def index_bag_frames(bag: str | Path, *, topic: str | None = None) -> BagFrames:
    """List the frames of a bag's image topic without decoding them.

    Args:
        bag: The bag folder, or its ``.mcap`` / ``.db3`` file.
        topic: The image topic; ``None`` when the bag has exactly one.

    Returns:
        The :class:`BagFrames`.

    Raises:
        BagError: The bag is unreadable, has no image topic, several without ``topic``, or
            no frame on the topic.
    """
    path = Path(bag)
    info = read_bag_info(path)
    topic = choose_image_topic(info, topic)
    times = tuple(raw.timestamp_ns for raw in iter_raw_image_messages(path, topic=topic))
    if not times:
        raise BagError(f"bag '{path}': topic '{topic}' holds no message")
    return BagFrames(path, topic, info.start_ns, times)


def read_frame_rgb(frames: BagFrames, index: int) -> np.ndarray:
    """Read and decode frame ``index`` (RGB ``uint8``) with the node's decoder.

    Raises:
        IndexError: ``index`` is not a frame of ``frames``.
        BagError: The bag cannot be read there.
        ImageDecodeError: The frame does not decode.
    """
    if not 0 <= index < frames.count:
        raise IndexError(index)
    stamp = frames.bag_times_ns[index]
    wanted = frames.occurrence(index)
    found = iter_image_messages(frames.bag, topic=frames.topic, start_ns=stamp,
                                stop_ns=stamp + 1)
    for position, (_, name, message) in enumerate(found):
        if position == wanted:
            return decode_image_message(message, source=name)
    raise BagError(f"bag '{frames.bag}': frame {index} at {stamp} ns is gone from "
                   f"'{frames.topic}'")


def jpeg_bytes(rgb: np.ndarray, *, quality: int) -> bytes:
    """``rgb`` encoded as JPEG by the package's encoder."""
    return bytes(encode_compressed_fields(rgb, "jpeg", quality=quality)["data"])


@dataclass(frozen=True)
class RecognizerTrack:
    """One recognizer's margin ``e - C_thre`` on every frame, as ``evaluate --bag`` decides.

    Attributes:
        name: The recognizer (state) name.
        threshold: ``C_thre``.
        margins: ``e - C_thre`` per frame; ``None`` where the frame did not decode.
        decided: The state the node publishes per frame (``e > C_thre``; with a view gate,
            held at its last in-view value while out of view); ``None`` likewise, or while
            the object was never in view.
        gate_margins: The view gate's margin per frame (``> 0``: in view); ``None`` without
            a gate or where the frame did not decode.
    """

    name: str
    threshold: float
    margins: tuple[float | None, ...]
    decided: tuple[bool | None, ...]
    gate_margins: tuple[float | None, ...] = ()


def recognizer_tracks(frames: BagFrames, recognizers: Sequence[Recognizer],
                      embedder: Embedder, *, batch_size: int = 32,
                      ) -> list[RecognizerTrack]:
    """Decide every recognizer on every frame, aligned with ``frames``.

    Args:
        frames: The frames (one topic) to decide.
        recognizers: The recognizers, made for ``embedder``'s model.
        embedder: The CLIP model.
        batch_size: Frames per forward pass.

    Returns:
        One :class:`RecognizerTrack` per recognizer, in the bank's order.
    """
    bank = RecognizerBank.build(list(recognizers), embedder)
    decisions, _ = decide_frames(frames.bag, bank, embedder, topic=frames.topic,
                                 batch_size=batch_size)
    positions = {(stamp, frames.occurrence(index)): index
                 for index, stamp in enumerate(frames.bag_times_ns)}
    seen: dict[int, int] = {}
    rows: list[tuple[float, ...] | None] = [None] * frames.count
    states: list[tuple[bool | None, ...] | None] = [None] * frames.count
    gates: list[tuple[float | None, ...] | None] = [None] * frames.count
    for decision in decisions:
        occurrence = seen.get(decision.bag_time_ns, 0)
        seen[decision.bag_time_ns] = occurrence + 1
        position = positions.get((decision.bag_time_ns, occurrence))
        if position is not None:
            rows[position] = decision.scores
            states[position] = decision.states
            gates[position] = decision.gate_margins
    thresholds = [float(value) for value in np.asarray(bank.thresholds)]
    tracks = []
    for column, (name, threshold) in enumerate(zip(bank.names, thresholds, strict=True)):
        margins = tuple(None if row is None else row[column] - threshold for row in rows)
        decided = tuple(None if row is None else row[column] for row in states)
        gate_margins = tuple(None if row is None else row[column] for row in gates)
        tracks.append(RecognizerTrack(name, threshold, margins, decided, gate_margins))
    return tracks
