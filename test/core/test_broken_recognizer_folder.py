"""A folder of good recognizer files and hostile ones: every good one loads, each broken one
is named in one short line, and the whole folder takes well under a second or two.

This is what the node's ``configure`` and ``~/reload`` read (``read_recognizers`` over
``load_recognizers``): before the bounded reader a file nested too deep made PyYAML raise
``RecursionError`` through ``load_recognizers``, so one such file stopped every recognizer
beside it from loading, and a few hundred bytes of aliases expanded for seconds.
"""

from __future__ import annotations

import os
import shutil
import time
from pathlib import Path

from clip_state_recognition.core.recognizer_file import load_recognizers
from clip_state_recognition.usecases.recognizer_loading import read_recognizers

REPO_ROOT = Path(__file__).resolve().parents[2]
GOOD = ("door_open", "light_on", "kitchen_clean")
GOOD_TEXT = (REPO_ROOT / "recognizers" / "fixture" / "door_open.yaml").read_bytes()
LAUGHS = "a: &a [lol, lol, lol, lol, lol, lol, lol, lol, lol]\n" + "".join(
    f"{name}: &{name} [{', '.join([f'*{previous}'] * 9)}]\n"
    for previous, name in zip("abcdefgh", "bcdefghi"))
BROKEN: dict[str, bytes] = {
    "deep_lists.yaml": ("[" * 20_000).encode(),
    "deep_mappings.yaml": "".join(f"{' ' * depth}k{depth}:\n"
                                  for depth in range(300)).encode(),
    "alias_expansion.yaml": LAUGHS.encode(),
    "recursive_alias.yaml": b"version: &v [*v]\n",
    "huge_file.yaml": b"name: " + b"x" * (5 * 1024 * 1024) + b"\n",
    "huge_value.yaml": GOOD_TEXT.replace(b"name: door_open", b"name: " + b"X" * 50_000),
    "huge_key.yaml": GOOD_TEXT + b"? " + b"k" * 50_000 + b"\n: 1\n",
    "huge_integer.yaml": b"version: " + b"9" * 5_000 + b"\n",
    "binary.yaml": bytes(range(256)) * 4,
    "nul_bytes.yaml": b"version: 1\nname: a\x00b\n",
    "wrong_types.yaml": b"version: 1\nname: [a]\nprompts: 3\nthreshold: {}\nmodel: x\n",
    "a_list.yaml": b"- 1\n- 2\n",
    "python_tag.yaml": b"!!python/object/apply:os.system [echo hi]\n",
    "newline_key.yaml": b"version: 1\n? \"a\\nb\"\n: 1\n",
}
MESSAGE_LIMIT = 400


def test_every_good_file_loads_and_each_broken_one_is_one_short_line(tmp_path: Path) -> None:
    for name in GOOD:
        shutil.copy(REPO_ROOT / "recognizers" / "fixture" / f"{name}.yaml", tmp_path)
    for name, data in BROKEN.items():
        (tmp_path / name).write_bytes(data)

    start = time.perf_counter()
    recognizers, errors = load_recognizers([tmp_path])
    elapsed = time.perf_counter() - start

    assert sorted(recognizer.name for recognizer in recognizers) == sorted(GOOD)
    named = {Path(str(error.path)).name: str(error) for error in errors}
    assert sorted(named) == sorted(BROKEN)
    for file_name, message in named.items():
        assert message.startswith(str(tmp_path / file_name)), message
        assert "\n" not in message, message
        assert len(message) - len(str(tmp_path / file_name)) <= MESSAGE_LIMIT, message
    assert "nested deeper than" in named["deep_lists.yaml"]
    assert "nested deeper than" in named["deep_mappings.yaml"]
    assert "expands to more than" in named["alias_expansion.yaml"]
    assert "recursive alias" in named["recursive_alias.yaml"]
    assert "larger than 65536 bytes" in named["huge_file.yaml"]
    assert "(50000 characters)" in named["huge_value.yaml"]
    assert "(50000 characters)" in named["huge_key.yaml"]
    assert elapsed < 2.0, f"the folder took {elapsed:.1f} s"


def test_the_node_configures_with_the_good_files_and_one_line_per_broken_one(
        tmp_path: Path) -> None:
    for name in GOOD:
        shutil.copy(REPO_ROOT / "recognizers" / "fixture" / f"{name}.yaml", tmp_path)
    for name, data in BROKEN.items():
        (tmp_path / name).write_bytes(data)
    logged: list[str] = []

    class Embedder:
        """Stands in for the model: the fixture recognizers' model, no text encoder run."""

        model_ref = None

    load = read_recognizers([tmp_path], Embedder(), error=logged.append,
                            warning=lambda line: None)

    assert sorted(recognizer.name for recognizer in load.require()) == sorted(GOOD)
    assert len(logged) == len(BROKEN)
    assert all("\n" not in line and len(line) < 600 for line in logged)


def test_a_pipe_named_as_a_recognizer_file_is_refused_instead_of_blocking(
        tmp_path: Path) -> None:
    pipe = tmp_path / "pipe.yaml"
    os.mkfifo(pipe)
    shutil.copy(REPO_ROOT / "recognizers" / "fixture" / "door_open.yaml", tmp_path)

    recognizers, errors = load_recognizers([pipe, tmp_path / "door_open.yaml"])

    assert [recognizer.name for recognizer in recognizers] == ["door_open"]
    assert [str(error) for error in errors] == [
        f"{pipe}: not a regular file (a pipe, socket or device); give a file"]


def test_a_symlink_loop_given_as_a_recognizer_file_is_one_refusal(tmp_path: Path) -> None:
    (tmp_path / "a.yaml").symlink_to(tmp_path / "b.yaml")
    (tmp_path / "b.yaml").symlink_to(tmp_path / "a.yaml")
    shutil.copy(REPO_ROOT / "recognizers" / "fixture" / "door_open.yaml", tmp_path)

    recognizers, errors = load_recognizers([tmp_path / "a.yaml", tmp_path])

    assert [recognizer.name for recognizer in recognizers] == ["door_open"]
    assert [str(error) for error in errors] == [
        f"{tmp_path / 'a.yaml'}: cannot read the file: Too many levels of symbolic links"]
