"""The node's cameras, ROS-free: an ``image_topics`` entry is ``camera:topic`` or ``topic``
(camera: its first segment); camera names are distinct topic tokens. Without ``image_topics``
the one camera is ``image_topic``'s, named ``""``."""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from clip_state_recognition.errors import ClipStateError

CAMERA_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


@dataclass(frozen=True)
class CameraTopic:
    """One camera: its name (``""`` for ``image_topic``'s) and image topic, as given."""

    camera: str
    topic: str


def camera_name_of(topic: str) -> str:
    """The camera name derived from a topic: its first segment (``/front/image`` -> front)."""
    segments = [segment for segment in topic.strip().lstrip("~").split("/") if segment]
    return segments[0] if segments else ""


def parse_camera_topics(entries: Sequence[str], *, parameter: str = "image_topics"
                        ) -> tuple[CameraTopic, ...]:
    """The cameras of ``image_topics`` entries, in order (``ClipStateError``: a bad entry)."""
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

