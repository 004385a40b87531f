"""``clip-state`` as a Unix tool: a reader that closes the pipe early gets no traceback."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

from clip_state_recognition.cli.main import EXIT_BROKEN_PIPE

REPO_ROOT = Path(__file__).resolve().parents[2]
SPEC = REPO_ROOT / "recognizers" / "prompt_specs" / "room_door_open.yaml"


def test_prompts_into_a_closed_pipe_exits_quietly() -> None:
    read_end, write_end = os.pipe()
    os.close(read_end)  # the reader (``head``) has gone before the first line
    try:
        completed = subprocess.run(
            [sys.executable, "-m", "clip_state_recognition.cli.main", "prompts", str(SPEC)],
            stdout=write_end, stderr=subprocess.PIPE, text=True, timeout=120, check=False,
            env={**os.environ, "PYTHONPATH": str(REPO_ROOT)})
    finally:
        os.close(write_end)
    assert "Traceback" not in completed.stderr and "BrokenPipeError" not in completed.stderr, (
        completed.stderr)
    assert completed.returncode == EXIT_BROKEN_PIPE
