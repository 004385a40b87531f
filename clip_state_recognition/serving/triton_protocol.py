"""What a Triton encoder server and its clients agree on: model names, tensors, identity.

Two models under one base name (default ``clip_state``), both answering ``EMBEDDING``
``FP32`` ``[D]``, L2-normalised: ``<base>_image`` takes ``IMAGE`` ``UINT8`` ``[H, W, 3]``
(the centre crop, normalised on the server); the optional ``<base>_text`` takes ``TEXT``
``BYTES`` ``[1]`` (one UTF-8 prompt). The image model's configuration ``parameters`` carry
its ``EncoderIdentity`` (:func:`identity_parameters`).
"""

from __future__ import annotations

import json
from collections.abc import Mapping
from dataclasses import asdict
from typing import Any

from clip_state_recognition.core.embedders import EncoderIdentity
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.preprocess import PreprocessConfig
from clip_state_recognition.core.safe_documents import load_json, one_line, shorten
from clip_state_recognition.errors import DocumentError

DEFAULT_TRITON_MODEL = "clip_state"
IMAGE_SUFFIX = "_image"
TEXT_SUFFIX = "_text"
IMAGE_INPUT = "IMAGE"
TEXT_INPUT = "TEXT"
EMBEDDING_OUTPUT = "EMBEDDING"
PARAMETER_PREFIX = "clip_state_"
PROTOCOL_VERSION = "1"


def image_model_name(base: str) -> str:
    """The Triton model name of the image encoder."""
    return base + IMAGE_SUFFIX


def text_model_name(base: str) -> str:
    """The Triton model name of the text encoder."""
    return base + TEXT_SUFFIX


def identity_parameters(identity: EncoderIdentity) -> dict[str, str]:
    """The model-configuration ``parameters`` (all strings) that carry ``identity``."""
    ref = identity.model_ref
    values = {
        "protocol": PROTOCOL_VERSION,
        "model_name": ref.name,
        "model_pretrained": ref.pretrained or "",
        "model_sha256": ref.checkpoint_sha256 or "",
        "model_weights_sha256": ref.weights_sha256 or "",
        "embedding_dim": str(identity.embedding_dim),
        "logit_scale": repr(float(identity.logit_scale)),
        "preprocess": json.dumps(asdict(identity.preprocess)),
        "device": identity.device,
    }
    return {PARAMETER_PREFIX + key: value for key, value in values.items()}


def parse_identity_parameters(parameters: Mapping[str, object], *, where: str) -> EncoderIdentity:
    """Read :class:`EncoderIdentity` back from ``parameters`` (``ValueError`` names a bad one)."""
    if not isinstance(parameters, Mapping):
        raise ValueError(f"{where}: model configuration 'parameters' is "
                         f"{shorten(parameters)}, not a mapping (not a clip-state encoder)")

    def value(key: str, default: str | None = None) -> str:
        entry = parameters.get(PARAMETER_PREFIX + key, default)
        if isinstance(entry, Mapping):
            entry = entry.get("string_value")
        if entry is None:
            raise ValueError(f"{where}: model configuration has no parameter "
                             f"'{PARAMETER_PREFIX}{key}' (not a clip-state encoder; serve it "
                             f"with 'clip-state serve' or 'clip-state triton-repo')")
        return str(entry)

    protocol = value("protocol")
    if protocol != PROTOCOL_VERSION:
        raise ValueError(f"{where}: encoder protocol {shorten(protocol)}, this client speaks "
                         f"{PROTOCOL_VERSION}; update the server or the client")
    try:
        # Any: indexed as sent; a malformed field is a KeyError/TypeError, caught below.
        preprocess_fields: Any = load_json(value("preprocess"))
        preprocess = PreprocessConfig(
            size=tuple(preprocess_fields["size"]), mean=tuple(preprocess_fields["mean"]),
            std=tuple(preprocess_fields["std"]),
            interpolation=str(preprocess_fields["interpolation"]),
            resize_mode=str(preprocess_fields["resize_mode"]),
            fill_color=int(preprocess_fields["fill_color"]))
        embedding_dim = int(value("embedding_dim"))
        logit_scale = float(value("logit_scale"))
    except (KeyError, TypeError, ValueError, OverflowError, DocumentError) as err:
        raise ValueError(f"{where}: parameter '{PARAMETER_PREFIX}preprocess', "
                         f"'embedding_dim' or 'logit_scale' is malformed "
                         f"({one_line(str(err), 120)})") from err
    ref = ModelRef(name=value("model_name"), pretrained=value("model_pretrained") or None,
                   checkpoint_sha256=value("model_sha256") or None,
                   weights_sha256=value("model_weights_sha256", "") or None)
    return EncoderIdentity(model_ref=ref, embedding_dim=embedding_dim, logit_scale=logit_scale,
                           preprocess=preprocess, device=value("device"))
