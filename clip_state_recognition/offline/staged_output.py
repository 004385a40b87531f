"""Write a command's output files all at once: staged in a hidden folder, then moved."""

from __future__ import annotations

import os
import shutil
import tempfile
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

from clip_state_recognition.errors import ClipStateError


@contextmanager
def staged_directory(out_dir: str | os.PathLike[str]) -> Iterator[Path]:
    """Yield a staging folder whose files are moved into ``out_dir`` on success.

    On an error ``out_dir`` is left as it was (and not created); each file arrives by an atomic
    rename from ``out_dir``'s nearest existing ancestor, replacing one of the same name.
    """
    target = Path(out_dir)
    if target.exists() and not target.is_dir():
        raise ClipStateError(f"{target}: exists and is not a folder; choose another --out")
    start = target.parent if not target.exists() else target
    base = next((folder for folder in (start, *start.parents) if folder.is_dir()), Path("."))
    try:
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name or 'out'}.staging-", dir=base))
    except OSError as error:
        raise ClipStateError(f"{target}: cannot write here: {error.strerror or error}") \
            from error
    try:
        yield staging
        target.mkdir(parents=True, exist_ok=True)
        for path in sorted(staging.rglob("*")):
            if path.is_file():
                destination = target / path.relative_to(staging)
                destination.parent.mkdir(parents=True, exist_ok=True)
                os.replace(path, destination)
    except OSError as error:
        raise ClipStateError(f"{target}: cannot write the output: {error.strerror or error}") \
            from error
    finally:
        shutil.rmtree(staging, ignore_errors=True)
