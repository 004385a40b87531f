"""The frames the backend parity is measured on: the demo bag and every fixture D_eval.

Shared by the ``encoders`` benchmark section and the backend tests, so both report on the
same frames: the 276 frames of ``data/demo_patrol`` (decoded as the node decodes them) and
the D_eval images of every fixture task, scored by every recognizer of
``recognizers/fixture/``.
"""

from __future__ import annotations

from dataclasses import dataclass
from functools import lru_cache
from pathlib import Path

import numpy as np

from clip_state_recognition.fixture.demo_patrol import DEMO_BAG
from clip_state_recognition.bags.bag_files import iter_image_messages
from clip_state_recognition.core.image_decode import decode_image_message
from clip_state_recognition.core.recognizer_file import Recognizer, load_recognizers
from clip_state_recognition.fixture.datasets import TASKS, render_split

REPO_ROOT = Path(__file__).resolve().parents[2]
FIXTURE_RECOGNIZERS = REPO_ROOT / "recognizers" / "fixture"


@dataclass(frozen=True)
class FrameSet:
    """Named RGB frames.

    Attributes:
        name: What the set is (``demo bag``, ``D_eval``).
        images: HxWx3 uint8 RGB frames.
        labels: One label per frame (bag time or image id), for reports.
    """

    name: str
    images: tuple[np.ndarray, ...]
    labels: tuple[str, ...]


@lru_cache(maxsize=1)
def demo_bag_frames() -> FrameSet:
    """Every frame of the demo bag, labelled by seconds after the bag's first message."""
    images, labels = [], []
    first: int | None = None
    for stamp, topic, message in iter_image_messages(DEMO_BAG):
        first = stamp if first is None else first
        images.append(decode_image_message(message, source=topic))
        labels.append(f"t={(stamp - first) / 1e9:.2f}s")
    return FrameSet("demo bag", tuple(images), tuple(labels))


@lru_cache(maxsize=1)
def eval_frames() -> FrameSet:
    """The D_eval images of every fixture task, labelled ``task:image id``."""
    images, labels = [], []
    for task in TASKS:
        split = render_split(task, "eval")
        images += split.images
        labels += [f"{task.name}:{item}" for item in split.ids]
    return FrameSet("D_eval", tuple(images), tuple(labels))


def fixture_recognizers() -> list[Recognizer]:
    """Every shipped fixture recognizer (an error if any file does not load)."""
    recognizers, errors = load_recognizers([FIXTURE_RECOGNIZERS])
    if errors:
        raise errors[0]
    return recognizers
