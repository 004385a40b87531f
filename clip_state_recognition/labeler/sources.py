"""What the labeler takes from the rest of the package (bags, the node's decoder, labels, the
scoring of ``clip-state evaluate --bag``), imported in this one place."""

from __future__ import annotations

import bisect
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

import numpy as np

from clip_state_recognition.bags.bag_files import (choose_image_topic, iter_image_messages,
                                                   iter_raw_image_messages, read_bag_info)
from clip_state_recognition.bags.image_encode import encode_compressed_fields
from clip_state_recognition.bags.labels import (GroundTruth, Interval, load_labels, parse_labels,
                                                save_labels)
from clip_state_recognition.core.bank import RecognizerBank, TextEmbedder
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.errors import BagError
from clip_state_recognition.usecases.bag_evaluation import (FrameDecision, ImageEmbedder,
                                                            decide_frames)

if TYPE_CHECKING:
    from clip_state_recognition.core.recognizer_file import Recognizer


class Embedder(ImageEmbedder, TextEmbedder, Protocol):
    """A CLIP model that embeds frames and prompts (e.g. ``ClipEmbedder``)."""

__all__ = ["BagFrames", "Embedder", "GroundTruth", "Interval", "RecognizerTrack",
           "index_bag_frames", "jpeg_bytes", "load_labels", "parse_labels", "read_frame_rgb",
           "recognizer_tracks", "save_labels"]


@dataclass(frozen=True)
class BagFrames:
    """A bag topic's frames: the bag's start (ns, labels' second zero), receive times (ns)."""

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
    """List the frames of a bag's image topic (``None``: its only one) without decoding."""
    path = Path(bag)
    info = read_bag_info(path)
    topic = choose_image_topic(info, topic)
    times = tuple(raw.timestamp_ns for raw in iter_raw_image_messages(path, topic=topic))
    if not times:
        raise BagError(f"bag '{path}': topic '{topic}' holds no message")
    return BagFrames(path, topic, info.start_ns, times)


def read_frame_rgb(frames: BagFrames, index: int) -> np.ndarray:
    """Read and decode frame ``index`` (RGB ``uint8``) with the node's decoder."""
    if not 0 <= index < frames.count:
        raise IndexError(index)
    stamp = frames.bag_times_ns[index]
    wanted = frames.occurrence(index)
    found = iter_image_messages(frames.bag, topic=frames.topic, start_ns=stamp, stop_ns=stamp + 1)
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
    """One recognizer on every frame as ``evaluate --bag`` decides: margins ``e - C_thre``, the
    published state and the gate margin; ``None`` if undecoded, never in view (state), ungated."""

    name: str
    threshold: float
    margins: tuple[float | None, ...]
    decided: tuple[bool | None, ...]
    gate_margins: tuple[float | None, ...] = ()


def recognizer_tracks(frames: BagFrames, recognizers: Sequence[Recognizer],
                      embedder: Embedder, *, batch_size: int = 32) -> list[RecognizerTrack]:
    """Decide every recognizer on every frame, one track each in the bank's order."""
    bank = RecognizerBank.build(list(recognizers), embedder)
    decisions, _ = decide_frames(frames.bag, bank, embedder, topic=frames.topic,
                                 batch_size=batch_size)
    positions = {(stamp, frames.occurrence(index)): index
                 for index, stamp in enumerate(frames.bag_times_ns)}
    seen: dict[int, int] = {}
    found: list[FrameDecision | None] = [None] * frames.count
    for decision in decisions:
        occurrence = seen.get(decision.bag_time_ns, 0)
        seen[decision.bag_time_ns] = occurrence + 1
        position = positions.get((decision.bag_time_ns, occurrence))
        if position is not None:
            found[position] = decision
    thresholds = [float(value) for value in np.asarray(bank.thresholds)]
    return [RecognizerTrack(
        name, threshold,
        tuple(None if item is None else item.scores[column] - threshold for item in found),
        tuple(None if item is None else item.states[column] for item in found),
        tuple(None if item is None else item.gate_margins[column] for item in found))
        for column, (name, threshold) in enumerate(zip(bank.names, thresholds, strict=True))]
