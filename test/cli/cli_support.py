"""What the ``clip-state`` end-to-end tests share: the tiny model's options, a prompt spec, ids.

The tests run the CLI in-process (``cli.main.main``) on the tiny random model, so they need no
download and take seconds; the prompt spec is the one-subject ``room_door`` spec they embed.
"""

from __future__ import annotations

from clip_state_recognition.core.model_spec import TINY_RANDOM_CONFIG

TINY_MODEL_OPTIONS = ["--model-config", str(TINY_RANDOM_CONFIG), "--device", "cpu"]
"""CLI options for the tiny random model on the CPU."""

ROOM_DOOR_PROMPT_SPEC = """\
version: 1
name: room_door
subject: door
true_state: open
false_state: closed
articles: [the]
wordings: [gate]
"""
"""A prompt spec file's text: the door open or closed, with "gate" as an extra wording."""


def bag_time_of_id(identifier: str) -> int | None:
    """The bag time (ns) of a bag frame's id (``t0012.250s@<ns>``), else ``None``."""
    _, at, value = str(identifier).rpartition("@")
    return int(value) if at and value.isdigit() else None
