"""The shared bounded reader: ordinary documents read as PyYAML / json read them, hostile
ones are refused in one line, quickly."""

from __future__ import annotations

import time

import pytest
import yaml

from clip_state_recognition.core.safe_documents import (
    clip_text,
    load_json,
    load_yaml,
    shorten,
)
from clip_state_recognition.errors import DocumentError

ORDINARY = """\
defaults: &defaults {polarity: 1, weight: 0.5}
prompts:
  - {<<: *defaults, text: an open door}
  - {<<: *defaults, text: the open door}
same: *defaults
when: 2025-05-01
"""


def test_ordinary_yaml_with_anchors_and_merge_keys_reads_as_pyyaml_reads_it() -> None:
    assert load_yaml(ORDINARY) == yaml.safe_load(ORDINARY)


@pytest.mark.parametrize(("text", "problem"), [
    ("[" * 40 + "]" * 40, "nested deeper than 32 levels at line 1, column 33"),
    ("a: &a [1]\n" + "".join(f"b{i}: &b{i} [*{'a' if i == 0 else f'b{i - 1}'}]\n"
                             for i in range(40)), "nests deeper than 32 levels"),
    ("a: &a [*a]\n", "recursive alias"),
    ("a: &a [1, 1, 1, 1, 1, 1, 1, 1, 1, 1]\n" + "".join(
        f"b{i}: &b{i} [{', '.join([f'*{chr(97) if i == 0 else f'b{i - 1}'}'] * 10)}]\n"
        for i in range(6)), "expands to more than 250000 values"),
    ("a: " + "9" * 5000, "a value cannot be read"),
    ("a: 2023-13-45", "month must be in 1..12"),
    ("!!python/object/apply:os.system [echo]", "could not determine a constructor"),
    ("a: 1\n---\nb: 2\n", "expected a single document"),
])
def test_hostile_yaml_is_refused_in_one_line(text: str, problem: str) -> None:
    start = time.perf_counter()
    with pytest.raises(DocumentError, match=problem) as refused:
        load_yaml(text)
    assert "\n" not in str(refused.value)
    assert time.perf_counter() - start < 0.5


def test_json_nested_past_the_limit_is_refused_before_json_recurses() -> None:
    with pytest.raises(DocumentError, match="nested deeper than 32 levels"):
        load_json("[" * 100_000)
    brackets_in_a_string = '{"a": ["' + "[" * 40 + '"]}'
    assert load_json(brackets_in_a_string) == {"a": ["[" * 40]}


def test_values_in_messages_are_cut_and_say_their_length() -> None:
    assert shorten("x" * 5000) == repr("x" * 60) + "... (5000 characters)"
    assert shorten(b"\0" * 100) == repr(b"\0" * 60) + "... (100 bytes)"
    assert len(shorten([[list(range(1000))] * 1000] * 1000)) < 130
    assert clip_text("a\nb") == "a\\nb"
    assert clip_text("k" * 100, limit=10) == "kkkkkkkkkk... (100 characters)"
