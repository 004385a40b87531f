"""The model identity exports are cached under (one function, so it can be re-pointed).

Today the identity is the checkpoint's SHA-256 for local weights, ``name/tag`` for a named
pretrained model, and for random init the architecture name plus, for a model-config file,
that file's SHA-256 (two configs with the same file name must not share an export).
"""

from __future__ import annotations

import hashlib
from pathlib import Path

from clip_state_recognition.core.model_spec import ModelSpec, file_sha256

EXPORT_FORMAT_VERSION = 1
"""Bumped whenever the exported graph changes (input/output names, opset, quantisation)."""


def model_identity(spec: ModelSpec) -> str:
    """A string that differs whenever the image tower's weights or architecture differ."""
    ref = spec.model_ref()
    if ref.weights_sha256:
        return f"weights:{ref.weights_sha256}"
    if ref.checkpoint_sha256:
        return f"sha256:{ref.checkpoint_sha256}"
    if ref.pretrained:
        return f"{ref.name}/{ref.pretrained}"
    if spec.config is not None and Path(spec.config).is_file():
        return f"random:{ref.name}:config-sha256:{file_sha256(Path(spec.config).resolve())}"
    return f"random:{ref.name}"


def cache_key(spec: ModelSpec, image_size: tuple[int, int]) -> str:
    """The folder name of the spec's exports: 16 hex digits of the identity's digest.

    Only the identity counts, not the name a recognizer file records, so
    ``--model-config models/fixture_clip`` and ``ModelSpec.fixture()`` share one folder.
    """
    identity = model_identity(spec)
    return hashlib.sha256(
        f"{identity}|{image_size[0]}x{image_size[1]}|v{EXPORT_FORMAT_VERSION}".encode()
    ).hexdigest()[:16]
