"""What doc/ARCHITECTURE.md says about the package's files, read back for the tests that check it.

Backticked names are the doc's claims: ``core/bank.RecognizerBank.evaluate_gated()`` names
``core/bank.py``, a table row's ``parameters.py`` names a module of its folder.
"""

from __future__ import annotations

import re
from pathlib import Path

REPO = Path(__file__).resolve().parents[1]
DOC = REPO / "doc" / "ARCHITECTURE.md"
PACKAGE = REPO / "clip_state_recognition"
FOLDERS = ("core", "ros", "usecases", "serving", "offline", "bags", "fixture", "bench", "cli",
           "demo", "labeler", "test")
_PATH = re.compile(r"\b((?:" + "|".join(FOLDERS) + r")/[\w/]*\w)(?:\.py)?")


def backticked(text: str) -> list[str]:
    """Every backticked span of ``text``."""
    return re.findall(r"`([^`]+)`", text)


def section(title: str) -> str:
    """The text of the ``## title...`` section, up to the next ``## ``."""
    text = DOC.read_text(encoding="utf-8")
    start = text.index("## " + title)
    end = text.find("\n## ", start + 3)
    return text[start:] if end < 0 else text[start:end]


def named_paths(text: str) -> list[str]:
    """The package-relative paths (``core/bank.py``) or repository paths (``test/...``) that
    the backticked spans of ``text`` name, in order; a dotted tail (a class, a function) is
    cut off, folders end with ``/``."""
    found: list[str] = []
    for span in backticked(text):
        for match in _PATH.finditer(span):
            path = match.group(1)
            root = REPO if path.startswith("test/") else PACKAGE
            if (root / f"{path}.py").is_file():
                found.append(f"{path}.py")
            elif (root / path).is_dir():
                found.append(path + "/")
            else:
                found.append(path + "?")
    return found
