"""doc/ARCHITECTURE.md is true to the tree: every module it names exists, every module is named.

The frame's path itself (which files a frame goes through) is checked on a running node by
``test/ros/test_frame_path.py``.
"""

from __future__ import annotations

import re

from architecture_doc import DOC, PACKAGE, backticked, named_paths


def test_every_path_the_architecture_names_exists():
    text = DOC.read_text(encoding="utf-8")
    missing = sorted({path for path in named_paths(text) if path.endswith("?")})
    assert not missing, f"{DOC.name} names paths the tree does not have: {missing}"


def test_every_module_is_named_in_the_architecture():
    words: set[str] = set()
    for span in backticked(DOC.read_text(encoding="utf-8")):
        words.update(re.findall(r"[A-Za-z_]\w*", span))
    modules = [path for path in PACKAGE.rglob("*.py")
               if path.stem not in {"__init__", "__main__"}]
    unnamed = sorted(str(path.relative_to(PACKAGE)) for path in modules
                     if path.stem not in words)
    assert not unnamed, f"{DOC.name} does not name these modules: {unnamed}"


def test_every_module_a_folder_table_lists_exists():
    text = DOC.read_text(encoding="utf-8")
    missing = []
    for folder, table in re.findall(r"\n### `([\w/]+)/`[^\n]*\n(.*?)(?=\n### |\n## |\Z)", text,
                                    flags=re.S):
        for row in table.splitlines():
            cells = row.split("|")
            if len(cells) < 3:
                continue
            for name in re.findall(r"`([\w/]+\.py)`", cells[1]):
                if not (PACKAGE / folder / name).is_file():
                    missing.append(f"{folder}/{name}")
    assert not missing, f"{DOC.name}'s module tables list files the tree lacks: {missing}"
