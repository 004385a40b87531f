"""The one atomic write: a failed write leaves the old file whole and no temporary behind."""

from __future__ import annotations

import json

import pytest

from clip_state_recognition.core.atomic_write import (write_atomically, write_json_atomically,
                                                      write_text_atomically)


def test_a_write_that_fails_half_way_keeps_the_old_file(tmp_path):
    target = tmp_path / "door_open.yaml"
    write_text_atomically(target, "old: whole\n")

    def half_then_fail(stream):
        stream.write("new: ha")
        raise OSError("disk full")

    with pytest.raises(OSError, match="disk full"):
        write_atomically(target, half_then_fail)
    assert target.read_text() == "old: whole\n"
    assert sorted(path.name for path in tmp_path.iterdir()) == ["door_open.yaml"]


def test_json_and_binary_writes_replace_the_file(tmp_path):
    target = tmp_path / "result.json"
    write_json_atomically(target, {"accuracy": 92.9})
    assert json.loads(target.read_text()) == {"accuracy": 92.9}
    binary = tmp_path / "sims.bin"
    write_atomically(binary, lambda stream: stream.write(b"\x00\x01"), binary=True)
    assert binary.read_bytes() == b"\x00\x01"
