"""Where exported image towers are kept, one folder per model identity.

The root is, in order: the ``cache_dir`` option (``--cache-dir``), the environment variable
``CLIP_STATE_CACHE_DIR``, ``$XDG_CACHE_HOME/clip_state_recognition/encoders``, and
``~/.cache/clip_state_recognition/encoders``. A model's folder holds

* ``image_fp32.onnx`` (the exported tower) and ``image_int8.onnx`` or
  ``image_int8_7bit_inner.onnx`` (dynamic int8 weights, 8-bit for CPUs with VNNI, 7-bit with
  fp32 first and last layers for AVX2-only ones),
* ``openvino_fp32/image.xml`` + ``image.bin`` (the OpenVINO IR) and
  ``openvino_compiled_<precision>/`` (OpenVINO's compiled-model cache, one folder per
  precision: from a shared folder OpenVINO can reuse a blob compiled at another precision
  hint, whose outputs are NaN),
* ``identity.json`` (the model identity it was exported from, and each export's seconds).

Files are written under a temporary name and renamed, so a crash mid-export never leaves a
half-written file that a later start would load.
"""

from __future__ import annotations

import contextlib
import json
import os
import shutil
import tempfile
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
    """One model's export folder.

    Args:
        root: The cache root (:func:`cache_root`).
        key: The model's folder name
            (:func:`~clip_state_recognition.core.embedders.cache_key`).
        identity: The model identity, written to ``identity.json`` with the first export.
    """

    def __init__(self, root: Path, key: str, *, identity: str = ""):
        self.folder = Path(root) / key
        self.identity = identity

    def onnx_path(self, precision: str) -> Path:
        """The ONNX file of the tower at ``fp32`` or an int8 scheme (``int8``,
        ``int8_7bit_inner``)."""
        return self.folder / f"image_{precision}.onnx"

    def openvino_ir(self, precision: str = "fp32") -> Path:
        """The OpenVINO IR (``.xml``; the ``.bin`` lies beside it) converted from ONNX."""
        return self.folder / f"openvino_{precision}" / "image.xml"

    def openvino_blobs(self, precision: str) -> Path:
        """OpenVINO's compiled-model cache folder (``CACHE_DIR``) for one precision."""
        return self.folder / f"openvino_compiled_{precision}"

    def ensure_folder(self) -> Path:
        """Create the folder (and the root) if needed.

        Raises:
            ModelLoadError: The folder cannot be created (read-only disk, a file in the way).
        """
        try:
            self.folder.mkdir(parents=True, exist_ok=True)
        except OSError as err:
            raise ModelLoadError(
                f"encoder cache {self.folder}: cannot create it ({err.strerror or err}); "
                f"pass a writable folder with --cache-dir or {CACHE_ENV}") from err
        return self.folder

    @contextlib.contextmanager
    def writing(self, target: Path) -> Iterator[Path]:
        """A temporary path to write ``target`` (file or folder) to; renamed on success.

        A file replaces the old one atomically; a folder that another process finished first
        is kept (both were exported from the same model).
        """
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
