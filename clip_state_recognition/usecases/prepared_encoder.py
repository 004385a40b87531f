"""An exported image encoder prepared by a child process, so that the node carries no torch.

The child (:data:`CHILD_MODULE`) chooses as ``ClipEmbedder`` would and writes the bundle and
:data:`CHOICE_FILE` under ``<encoder cache>/prepared/<key>`` (no bundle if it chose torch)."""

from __future__ import annotations

import contextlib
import hashlib
import json
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import TypedDict

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.encoders.cpu_features import cpu_features
from clip_state_recognition.core.encoders.encoder_cache import cache_root
from clip_state_recognition.core.embedders import model_identity
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.recognizer_file import recognizer_files
from clip_state_recognition.core.safe_documents import (JsonValue, json_number, load_json,
                                                        one_line, read_text)
from clip_state_recognition.errors import DocumentError, ModelLoadError

CHILD_MODULE = "clip_state_recognition.cli.prepare_encoder"
PREPARED_FOLDER = "prepared"
CHOICE_FILE = "choice.json"
REQUEST_FILE = "request.json"
ERROR_FILE = "error.txt"
PREPARE_FORMAT = 1
"""Bump when what the child writes changes: older prepared folders are then ignored."""


class RequestedModel(TypedDict):
    """The model a request names (``ModelSpec``'s fields, paths absolute)."""

    name: str
    pretrained: str | None
    checkpoint: str | None
    config: str | None


class PrepareRequest(TypedDict):
    """The child's request, ``request.json`` (made by :func:`prepare_request`)."""

    format: int
    spec: RequestedModel
    backend: str
    precision: str
    device: str
    threads: int | None
    cache_dir: str | None
    parity_frames: str | None
    recognizers: list[str]


def _items(value: JsonValue) -> list[JsonValue] | str | dict[str, JsonValue]:
    """``value`` if it can be iterated (a list, a string or an object), else ``TypeError``."""
    if isinstance(value, (list, str, dict)):
        return value
    raise TypeError(f"expected a list, got {type(value).__name__}")


@dataclass(frozen=True)
class PreparedChoice:
    """What the child chose (``choice.json``; backend ``torch``: load torch in-process)."""

    backend: str
    precision: str
    cpu: str
    fallback_reason: str | None = None
    rejected: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()
    seconds: float = 0.0

    @classmethod
    def from_json(cls, document: JsonValue) -> PreparedChoice:
        """Parse ``choice.json``; ``TypeError`` or ``KeyError`` if not of this format."""
        if not isinstance(document, dict) or document.get("format") != PREPARE_FORMAT:
            raise TypeError("not a prepared-encoder choice of this format")
        fallback = document.get("fallback_reason")
        return cls(backend=str(document["backend"]), precision=str(document["precision"]),
                   cpu=str(document["cpu"]),
                   fallback_reason=None if fallback is None else str(fallback),
                   rejected=tuple(str(item) for item in _items(document["rejected"])),
                   warnings=tuple(str(item) for item in _items(document["warnings"])),
                   seconds=float(json_number(document["seconds"])))

    def to_json(self) -> dict[str, JsonValue]:
        """The ``choice.json`` document."""
        return {"format": PREPARE_FORMAT, **asdict(self), "rejected": list(self.rejected),
                "warnings": list(self.warnings)}


def prepare_request(spec: ModelSpec, *, backend: str, precision: str, device: str,
                    threads: int | None, cache_dir: Path | None, parity_frames: Path | None,
                    recognizer_paths: Sequence[Path]) -> PrepareRequest:
    """The child's request: what it loads and checks (JSON; every path absolute)."""
    def path(value: Path | None) -> str | None:
        return None if value is None else str(Path(value).expanduser().resolve())

    return {"format": PREPARE_FORMAT,
            "spec": {"name": spec.name, "pretrained": spec.pretrained,
                     "checkpoint": path(spec.checkpoint), "config": path(spec.config)},
            "backend": backend, "precision": precision, "device": device, "threads": threads,
            "cache_dir": path(cache_dir), "parity_frames": path(parity_frames),
            "recognizers": [str(item) for item in recognizer_files(recognizer_paths)]}


def spec_of(request: PrepareRequest) -> ModelSpec:
    """The :class:`ModelSpec` a request names."""
    spec = request["spec"]
    return ModelSpec(name=spec["name"], pretrained=spec["pretrained"],
                     checkpoint=None if spec["checkpoint"] is None else Path(spec["checkpoint"]),
                     config=None if spec["config"] is None else Path(spec["config"]))


def prepared_folder(request: PrepareRequest) -> Path:
    """Where the request's bundle and choice live: keyed by request, model, CPU and recognizers."""
    digest = hashlib.sha256()
    cpu = cpu_features()
    digest.update(json.dumps({"request": request, "identity": model_identity(spec_of(request)),
                              "cpu": [cpu.describe(), sorted(cpu.flags)]},
                             sort_keys=True).encode())
    for name in request["recognizers"]:
        try:
            digest.update(name.encode() + b"\0" + Path(name).read_bytes())
        except OSError:  # unreadable: its load reports it
            digest.update(name.encode() + b"\0?")
    return cache_root(request["cache_dir"]) / PREPARED_FOLDER / digest.hexdigest()[:16]


def read_choice(folder: Path) -> PreparedChoice | None:
    """The folder's choice, or ``None`` when it has none this version can read."""
    try:
        return PreparedChoice.from_json(load_json(read_text(folder / CHOICE_FILE)))
    except (OSError, UnicodeDecodeError, DocumentError, TypeError, KeyError, ValueError):
        return None


def prepare_encoder(request: PrepareRequest, *, log: Callable[[str], object]
                    ) -> tuple[Path, PreparedChoice]:
    """The prepared folder and choice for ``request``, running the child unless cached."""
    folder = prepared_folder(request)
    choice = read_choice(folder)
    if choice is not None:
        return folder, choice
    # Written in a scratch folder, renamed into place once complete (nodes starting at once).
    try:
        folder.parent.mkdir(parents=True, exist_ok=True)
        scratch = Path(tempfile.mkdtemp(prefix=f".{folder.name}-", dir=folder.parent))
    except OSError as error:
        raise ModelLoadError(f"encoder cache {folder.parent}: cannot write there "
                             f"({one_line(str(error))}); point the node's encoder_cache_dir "
                             "(--cache-dir) at a writable folder") from error
    try:
        (scratch / REQUEST_FILE).write_text(json.dumps(request, indent=2) + "\n", encoding="utf-8")
        started = time.monotonic()
        _run_child(["bundle", str(scratch)], scratch / ERROR_FILE)
        if read_choice(scratch) is None:
            raise ModelLoadError(f"encoder preparation in {scratch}: the child wrote no "
                                 f"readable {CHOICE_FILE}")
        if folder.is_dir() and read_choice(folder) is None:  # left by an older version
            shutil.rmtree(folder, ignore_errors=True)
        with contextlib.suppress(OSError):  # another process put it there first
            scratch.rename(folder)
    finally:
        shutil.rmtree(scratch, ignore_errors=True)
    choice = read_choice(folder)
    if choice is None:
        raise ModelLoadError(f"encoder preparation: {folder} could not be written; point "
                             "the node's encoder_cache_dir (--cache-dir) at a writable folder")
    log(f"encoder prepared in a child process in {time.monotonic() - started:.1f} s "
        f"(torch stays out of this process): {folder}")
    return folder, choice


def encode_texts_in_child(folder: Path, prompts: list[str], *, log: Callable[[str], object]
                          ) -> NDArray[np.float32]:
    """Embeddings of prompts a prepared bundle lacks, encoded by a child with torch."""
    started = time.monotonic()
    with tempfile.TemporaryDirectory(prefix="clip-state-texts-") as scratch:
        asked, answer = Path(scratch) / "prompts.json", Path(scratch) / "embeddings.npy"
        asked.write_text(json.dumps(prompts), encoding="utf-8")
        _run_child(["texts", str(folder), str(asked), str(answer)], Path(scratch) / ERROR_FILE)
        embeddings = np.load(answer)
    log(f"{len(prompts)} prompt(s) the encoder cache lacked encoded in a child process in "
        f"{time.monotonic() - started:.1f} s")
    return np.asarray(embeddings, dtype=np.float32)


def _run_child(arguments: list[str], error_file: Path) -> None:
    """Run the child; raise its error (the line it wrote, else its stderr's end)."""
    error_file.unlink(missing_ok=True)
    process = subprocess.run([sys.executable, "-m", CHILD_MODULE, *arguments, str(error_file)],
                             stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL,
                             stderr=subprocess.PIPE, check=False)
    if process.returncode == 0:
        return
    if error_file.is_file():
        raise ModelLoadError(error_file.read_text(encoding="utf-8").strip())
    tail = process.stderr.decode("utf-8", "replace").strip().splitlines()[-5:]
    raise ModelLoadError(f"encoder preparation ({CHILD_MODULE}) exited with "
                         f"{process.returncode}: {one_line(' | '.join(tail)) or 'no output'}")
