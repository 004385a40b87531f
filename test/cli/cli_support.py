"""What the ``clip-state`` end-to-end tests share: the tiny model's options and a prompt spec.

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
