"""Write a file all at once: a hidden temporary file in the same folder, flushed, then renamed
(a reader sees the old file or the new one; on an error the target is untouched)."""

from __future__ import annotations

import json
import os
import tempfile
from collections.abc import Callable
from pathlib import Path
from typing import IO, Literal, overload


@overload
def write_atomically(path: str | os.PathLike[str], write: Callable[[IO[str]], object], *,
                     binary: Literal[False] = False) -> Path: ...


@overload
def write_atomically(path: str | os.PathLike[str], write: Callable[[IO[bytes]], object], *,
                     binary: Literal[True]) -> Path: ...


def write_atomically(path: str | os.PathLike[str],
                     write: Callable[[IO[str]], object] | Callable[[IO[bytes]], object], *,
                     binary: bool = False) -> Path:
    """Call ``write(stream)`` on a temporary file (UTF-8 unless ``binary``) renamed to ``path``."""
    target = Path(path)
    temporary: str | None = None
    try:
        with tempfile.NamedTemporaryFile("wb" if binary else "w",
                                         encoding=None if binary else "utf-8",
                                         dir=target.parent, prefix=f".{target.name}.",
                                         suffix=".tmp", delete=False) as stream:
            temporary = stream.name
            write(stream)
            stream.flush()
            os.fsync(stream.fileno())
        os.replace(temporary, target)
        temporary = None
    finally:
        if temporary is not None and os.path.exists(temporary):
            os.unlink(temporary)
    return target


def write_text_atomically(path: str | os.PathLike[str], text: str) -> Path:
    """Write ``text`` (UTF-8) to ``path`` atomically; see :func:`write_atomically`."""
    return write_atomically(path, lambda stream: stream.write(text))


def write_json_atomically(path: str | os.PathLike[str], document: object) -> Path:
    """Write ``document`` as indented JSON (ending in a newline) to ``path`` atomically."""
    return write_text_atomically(path, json.dumps(document, indent=2) + "\n")
