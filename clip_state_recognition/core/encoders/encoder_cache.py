"""Where exported image towers are kept, one folder per model identity.

The root is ``--cache-dir``, else ``$CLIP_STATE_CACHE_DIR``, else
``$XDG_CACHE_HOME/clip_state_recognition/encoders``. A model's folder holds ``image_fp32.onnx``
and ``image_int8.onnx`` or ``image_int8_7bit_inner.onnx`` (CPUs with and without VNNI), the
OpenVINO IR ``openvino_fp32/image.xml`` + ``.bin``, OpenVINO's compiled-model cache per
precision (``openvino_compiled_<precision>/``: a blob of another precision gives NaN) and
``identity.json`` (the model identity, each export's seconds).
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
import time
from collections.abc import Iterator
from pathlib import Path

from clip_state_recognition.core.safe_documents import JsonValue, load_json, read_text
from clip_state_recognition.errors import DocumentError, ModelLoadError

CACHE_ENV = "CLIP_STATE_CACHE_DIR"
CACHE_SUBDIR = Path("clip_state_recognition") / "encoders"


def cache_root(cache_dir: str | Path | None = None) -> Path:
    """The cache root the option, the environment or the XDG default names."""
    if cache_dir is not None and str(cache_dir):
        return Path(cache_dir).expanduser()
    if os.environ.get(CACHE_ENV):
        return Path(os.environ[CACHE_ENV]).expanduser()
    xdg = os.environ.get("XDG_CACHE_HOME")
    base = Path(xdg).expanduser() if xdg else Path("~/.cache").expanduser()
    return base / CACHE_SUBDIR


class EncoderCache:
    """One model's export folder, ``key`` (:func:`~.embedders.cache_key`) under ``root``."""

    def __init__(self, root: Path, key: str, *, identity: str = ""):
        self.folder = Path(root) / key
        self.identity = identity

    def onnx_path(self, precision: str) -> Path:
        """The ONNX file of the tower at ``fp32`` or an int8 scheme's name."""
        return self.folder / f"image_{precision}.onnx"

    def openvino_ir(self, precision: str = "fp32") -> Path:
        """The OpenVINO IR's ``.xml`` (the ``.bin`` lies beside it)."""
        return self.folder / f"openvino_{precision}" / "image.xml"

    def openvino_blobs(self, precision: str) -> Path:
        """OpenVINO's ``CACHE_DIR`` for one precision."""
        return self.folder / f"openvino_compiled_{precision}"

    def ensure_folder(self) -> Path:
        """Create the folder (and the root) if needed (``ModelLoadError`` if it cannot)."""
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ModelLoadError(
                f"encoder cache {self.folder}: cannot create it ({err.strerror or err}); "
                f"pass a writable folder with --cache-dir or {CACHE_ENV}") from err
        return self.folder

    @contextlib.contextmanager
    def writing(self, target: Path) -> Iterator[Path]:
        """A temporary path to write ``target`` (file or folder) to; renamed on success."""
        self.ensure_folder()
        target.parent.mkdir(parents=True, exist_ok=True)
        staging = Path(tempfile.mkdtemp(prefix=f".{target.name}.", dir=target.parent))
        try:
            yield staging / target.name
            try:
                os.replace(staging / target.name, target)
            except OSError:
                if not target.is_dir():  # a folder already there: another process won
                    raise
        finally:
            shutil.rmtree(staging, ignore_errors=True)

    @contextlib.contextmanager
    def exporting(self, target: Path, name: str, **fields: JsonValue) -> Iterator[Path]:
        """:meth:`writing`, then the seconds it took recorded as ``export_s.<name>``."""
        start = time.perf_counter()
        with self.writing(target) as staged:
            yield staged
        self.record(**{f"export_s.{name}": round(time.perf_counter() - start, 3)}, **fields)

    def read_identity(self) -> dict[str, JsonValue]:
        """``identity.json`` as a dict (empty when missing or unreadable)."""
        try:
            document = load_json(read_text(self.folder / "identity.json"))
        except (OSError, UnicodeDecodeError, DocumentError):
            return {}
        return document if isinstance(document, dict) else {}

    def record(self, **fields: JsonValue) -> None:
        """Merge ``fields`` into ``identity.json``."""
        document = self.read_identity()
        document.setdefault("identity", self.identity)
        document.update(fields)
        target = self.folder / "identity.json"
        with self.writing(target) as staged:
            staged.write_text(json.dumps(document, indent=2, sort_keys=True) + "\n",
                              encoding="utf-8")
