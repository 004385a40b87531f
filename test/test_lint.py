"""The house rules, enforced: ruff at 99 columns, mypy on the package, the layer contracts.

Each tool runs on this checkout (``ruff.toml``, and ``[mypy]`` / ``[importlinter]`` in
``setup.cfg``); a failure shows the tool's own report. ``make lint`` runs the same three.
"""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import pytest

REPO_ROOT = Path(__file__).resolve().parents[1]
TOOLS = Path(sys.executable).parent
COMMANDS = {
    "ruff": [str(TOOLS / "ruff"), "check", "."],
    "mypy": [sys.executable, "-m", "mypy"],
    "lint-imports": [str(TOOLS / "lint-imports")],
}


@pytest.mark.not_on_robot_stack("ruff, mypy and import-linter are development tools, "
                                "pinned in requirements.txt only")
@pytest.mark.parametrize("tool", list(COMMANDS))
def test_tool_reports_nothing(tool: str) -> None:
    # PYTHONPATH: analyse this checkout's package, not an installed copy.
    environment = {**os.environ, "PYTHONPATH": str(REPO_ROOT)}
    completed = subprocess.run(COMMANDS[tool], cwd=REPO_ROOT, env=environment,
                               capture_output=True, text=True, timeout=600, check=False)
    assert completed.returncode == 0, (
        f"{tool} found problems (exit {completed.returncode}):\n"
        f"{completed.stdout}\n{completed.stderr}")
