"""A CLIP model's identity by its weights: one fingerprint whatever file format holds them.

The SHA-256 after :data:`FINGERPRINT_SCHEME` of the state dict's keys in sorted order (a
``state_dict`` wrapper and a ``module.`` prefix unwrapped), each key's name, dtype kind and
shape, then its values: floats as little-endian ``float32`` (fp16 weights and an fp32 copy
agree), others little-endian in their own dtype. Cached in memory and in a JSON file
(``$XDG_CACHE_HOME/clip_state_recognition/weights_fingerprints.json``, or
``$CLIP_STATE_FINGERPRINT_CACHE``; empty: off) by resolved path, size and mtime.
"""

from __future__ import annotations

import hashlib
import json
import os
import threading
from collections.abc import Iterator, Mapping
from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.atomic_write import write_atomically
from clip_state_recognition.core.safe_documents import (JsonValue, first_line, load_json,
                                                        one_line, read_text, shorten)
from clip_state_recognition.errors import DocumentError, ModelLoadError

FINGERPRINT_SCHEME = b"clip_state_recognition weights fingerprint v1\n"
"""Prefix of every hashed stream; bump it when the rule changes."""
CACHE_ENV = "CLIP_STATE_FINGERPRINT_CACHE"
MAX_CACHE_BYTES = 16 * 1024 * 1024
MAX_SAFETENSORS_HEADER = 100 * 1024 * 1024
"""The largest ``.safetensors`` header read (the safetensors library's limit)."""

_memory: dict[tuple[str, int, int], str] = {}
_lock = threading.Lock()


def cache_path() -> Path | None:
    """The JSON file fingerprints are cached in, or ``None`` when it is off."""
    override = os.environ.get(CACHE_ENV)
    if override is not None:
        return Path(override).expanduser() if override.strip() else None
    base = Path(os.environ.get("XDG_CACHE_HOME") or Path.home() / ".cache")
    return base / "clip_state_recognition" / "weights_fingerprints.json"


def _file_key(path: Path) -> tuple[str, int, int]:
    status = path.stat()
    return str(path.resolve()), status.st_size, status.st_mtime_ns


def _read_cache(file: Path) -> dict[str, str]:
    try:
        document = load_json(read_text(file, max_bytes=MAX_CACHE_BYTES), max_chars=MAX_CACHE_BYTES)
    except (OSError, ValueError, DocumentError):  # UnicodeDecodeError is a ValueError
        return {}
    return {str(k): str(v) for k, v in document.items()} if isinstance(document, dict) else {}


def _write_cache(file: Path, entries: dict[str, str]) -> None:
    """Write the cache atomically (one that cannot be written is only a lost speed-up)."""
    try:
        file.parent.mkdir(parents=True, exist_ok=True)
        write_atomically(file, lambda stream: json.dump(entries, stream, indent=0, sort_keys=True))
    except OSError:
        return


_SAFETENSORS_DTYPES: dict[str, tuple[str, str]] = {
    "F64": ("<f8", "float"), "F32": ("<f4", "float"), "F16": ("<f2", "float"),
    "BF16": ("<u2", "float"), "I64": ("<i8", "int64"), "I32": ("<i4", "int32"),
    "I16": ("<i2", "int16"), "I8": ("i1", "int8"), "U8": ("u1", "uint8"), "BOOL": ("?", "bool"),
}
"""safetensors dtype -> (NumPy dtype of the stored bytes, kind hashed)."""

type StoredArray = NDArray[np.generic[object]]


def _hash_tensors(tensors: Iterator[tuple[str, str, StoredArray]]) -> str:
    digest = hashlib.sha256(FINGERPRINT_SCHEME)
    for key, kind, values in tensors:
        canonical = values.astype(np.float32) if kind == "float" else values
        canonical = np.ascontiguousarray(
            canonical.astype(canonical.dtype.newbyteorder("<"), copy=False))
        digest.update(f"{key}\0{kind}\0{tuple(canonical.shape)}\n".encode())
        digest.update(canonical.tobytes())
    return digest.hexdigest()


def _torch_tensors(state_dict: Mapping[str, object]) -> Iterator[tuple[str, str, StoredArray]]:
    import torch

    for key in sorted(state_dict):
        tensor = state_dict[key]
        if not isinstance(tensor, torch.Tensor):
            continue
        values = tensor.detach().to("cpu")
        if values.is_floating_point():
            yield key, "float", values.to(torch.float32).contiguous().numpy()
        else:
            yield key, str(values.dtype).removeprefix("torch."), values.contiguous().numpy()


def _header_entry(entry: JsonValue) -> tuple[str, JsonValue, JsonValue]:
    if not isinstance(entry, dict):
        raise TypeError(f"a tensor entry {shorten(entry)} is not a JSON object")
    dtype = entry["dtype"]
    if not isinstance(dtype, str) or dtype not in _SAFETENSORS_DTYPES:
        raise KeyError(dtype)
    return dtype, entry["data_offsets"], entry["shape"]


def _offsets(value: JsonValue) -> tuple[int, int]:
    if isinstance(value, list) and len(value) == 2:
        begin, end = value
        if isinstance(begin, int) and isinstance(end, int):
            return begin, end
    raise TypeError(f"data_offsets {shorten(value)} are not two integers")


def _shape(value: JsonValue) -> int | list[int] | None:
    if value is None or isinstance(value, int):
        return value
    if isinstance(value, list):
        dims = [dim for dim in value if isinstance(dim, int)]
        if len(dims) == len(value):
            return dims
    raise TypeError(f"shape {shorten(value)} is not a list of integers")


def _safetensors_tensors(path: Path) -> Iterator[tuple[str, str, StoredArray]]:
    with open(path, "rb") as stream:
        header_size = int.from_bytes(stream.read(8), "little")
        if header_size > MAX_SAFETENSORS_HEADER:
            raise ValueError(f"a header of {header_size} bytes, more than "
                             f"{MAX_SAFETENSORS_HEADER}")
        header = load_json(stream.read(header_size), max_chars=MAX_SAFETENSORS_HEADER)
    if not isinstance(header, dict):
        raise ValueError("the header is not a JSON object")
    body = np.memmap(path, dtype=np.uint8, mode="r", offset=8 + header_size)
    names = [name for name in header if name != "__metadata__"]
    prefix = "module." if names and all(name.startswith("module.") for name in names) else ""
    for key in sorted(name[len(prefix):] for name in names):
        dtype, offsets, shape = _header_entry(header[prefix + key])
        stored, kind = _SAFETENSORS_DTYPES[dtype]
        begin, end = _offsets(offsets)
        values: StoredArray = body[begin:end].view(np.dtype(stored)).reshape(_shape(shape))
        if dtype == "BF16":
            values = (values.astype(np.uint32) << 16).view(np.float32)
        yield key, kind, values


def _safetensors_fingerprint(path: Path) -> str:
    try:
        return _hash_tensors(_safetensors_tensors(path))
    except (OSError, ValueError, KeyError, TypeError, AttributeError, DocumentError) as err:
        raise ModelLoadError(f"model weights {path}: not a readable .safetensors file "
                             f"({one_line(str(err), 120)})") from err


def read_state_dict(path: Path) -> Mapping[str, object]:
    """The state dict in a weights file ``torch.load`` reads (or a TorchScript archive)."""
    import torch

    try:
        checkpoint: object = torch.load(str(path), map_location="cpu", weights_only=True)
    except Exception as err:  # torch raises many kinds
        try:
            checkpoint = dict(torch.jit.load(str(path), map_location="cpu").state_dict())
        except Exception:  # not TorchScript either: report the first error
            raise ModelLoadError(f"model weights {path}: cannot read them "
                                 f"({first_line(err)})") from err
        for key in ("input_resolution", "context_length", "vocab_size"):
            checkpoint.pop(key, None)
    if isinstance(checkpoint, Mapping) and isinstance(checkpoint.get("state_dict"), Mapping):
        checkpoint = checkpoint["state_dict"]
    if not isinstance(checkpoint, Mapping):
        raise ModelLoadError(f"model weights {path}: holds a {type(checkpoint).__name__}, "
                             "not a state dict")
    if checkpoint and all(str(key).startswith("module.") for key in checkpoint):
        checkpoint = {str(key)[len("module."):]: value for key, value in checkpoint.items()}
    return checkpoint


def _compute(path: Path) -> str:
    if path.suffix == ".safetensors":
        return _safetensors_fingerprint(path)
    return _hash_tensors(_torch_tensors(read_state_dict(path)))


def weights_fingerprint(path: str | Path) -> str:
    """The 64 hex digits of the weights in ``path`` (any format), once per file version."""
    file = Path(path)
    try:
        key = _file_key(file)
    except OSError as err:
        raise ModelLoadError(f"model weights {file}: cannot read it "
                             f"({err.strerror or err})") from err
    with _lock:
        if key in _memory:
            return _memory[key]
    cache_file = cache_path()
    entries = _read_cache(cache_file) if cache_file is not None else {}
    disk_key = f"{key[0]}|{key[1]}|{key[2]}"
    fingerprint = entries.get(disk_key)
    if fingerprint is None:
        fingerprint = _compute(file)
        if cache_file is not None:
            entries = _read_cache(cache_file)
            entries[disk_key] = fingerprint
            _write_cache(cache_file, entries)
    with _lock:
        _memory[key] = fingerprint
    return fingerprint
