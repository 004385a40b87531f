"""The node's cameras, ROS-free: one camera is a camera list of one.

An ``image_topics`` entry is ``camera:topic`` or just ``topic``, whose camera is then the
topic's first segment (``/front/image_raw`` is ``front``). Camera names become topic tokens
(``<state_prefix>/<camera>/<name>``): letters, digits and ``_``, starting with a letter, and
distinct. Without ``image_topics`` the one camera is ``image_topic``'s, named ``""`` (its
states are ``<state_prefix>/<name>``).
"""

from __future__ import annotations

import re
from collections.abc import Sequence
from dataclasses import dataclass

from clip_state_recognition.errors import ClipStateError

CAMERA_NAME = re.compile(r"[A-Za-z][A-Za-z0-9_]*")


@dataclass(frozen=True)
class CameraTopic:
    """One camera of the node: its name (``""`` for ``image_topic``'s) and image topic, as
    given (the node resolves relative names)."""

    camera: str
    topic: str


def camera_name_of(topic: str) -> str:
    """The camera name derived from a topic: its first segment (``/front/image`` -> front)."""
    segments = [segment for segment in topic.strip().lstrip("~").split("/") if segment]
    return segments[0] if segments else ""


def parse_camera_topics(entries: Sequence[str], *, parameter: str = "image_topics"
                        ) -> tuple[CameraTopic, ...]:
    """The cameras of the ``image_topics`` parameter's entries, in the order given;
    ``ClipStateError`` for an entry without a topic, a bad camera name or a duplicate."""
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

