"""Write a torch-free encoder bundle (``core.encoders.exported``) from a model and recognizers."""

from __future__ import annotations

import json
import os
import shutil
import warnings
from collections.abc import Mapping, Sequence
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from clip_state_recognition.core.encoders.exported import (BUNDLE_FORMAT, MANIFEST,
                                                         TEXT_EMBEDDINGS, image_file_for)
from clip_state_recognition.core.embedders import model_identity
from clip_state_recognition.core.encoders.onnx_export import ensure_onnx
from clip_state_recognition.core.encoders.selection import (encoder_cache_for,
                                                            select_image_encoder)
from clip_state_recognition.core.recognizer_file import Recognizer
from clip_state_recognition.errors import EncoderFallbackWarning, ModelLoadError

if TYPE_CHECKING:
    from clip_state_recognition.core.embedding import ClipEmbedder


def export_bundle(embedder: ClipEmbedder, recognizers: Sequence[Recognizer], folder: Path, *,
                  precisions: Sequence[str] = ("fp32", "int8"),
                  cache_dir: str | Path | None = None) -> dict[str, Any]:
    """Write the bundle for ``recognizers`` into ``folder`` (each tower parity-checked first)."""
    if folder.exists() and not folder.is_dir():
        raise ModelLoadError(f"encoder bundle {folder}: is a file; give a folder")
    folder.mkdir(parents=True, exist_ok=True)
    cache = encoder_cache_for(embedder.spec, embedder.image_size, cache_dir)
    parity: dict[str, float] = {}
    towers: dict[str, Path] = {}
    for precision in dict.fromkeys(precisions):
        if precision not in ("fp32", "int8"):
            raise ModelLoadError(f"encoder bundle: precision '{precision}' is not exported "
                                 f"(fp32 or int8; bf16 runs the fp32 tower on OpenVINO)")
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EncoderFallbackWarning)
            choice = select_image_encoder(model=embedder.model, spec=embedder.spec,
                                          reference=embedder.torch_reference(),
                                          preprocess=embedder.preprocess_config,
                                          backend="onnxruntime", precision=precision,
                                          threads=embedder.threads, cache_dir=cache_dir)
        if choice.fallback_reason is not None or choice.parity is None:
            raise ModelLoadError(f"encoder bundle {folder}: onnxruntime {precision} failed "
                                 f"({choice.fallback_reason}); leave it out of --precisions")
        towers[precision] = ensure_onnx(cache, embedder.model.visual, embedder.image_size,
                                        precision)
        parity[f"onnxruntime {precision}"] = choice.parity.min_cosine
    return write_bundle(embedder, recognizers, folder, towers=towers, parity=parity)


def write_bundle(embedder: ClipEmbedder, recognizers: Sequence[Recognizer], folder: Path, *,
                 towers: Mapping[str, Path], parity: Mapping[str, float]) -> dict[str, Any]:
    """Write the ONNX ``towers``, prompt embeddings and manifest (returned) into ``folder``."""
    for precision, source in towers.items():
        target = folder / image_file_for(precision)
        target.unlink(missing_ok=True)
        try:
            os.link(source, target)
        except OSError:  # another file system
            shutil.copyfile(source, target)
    prompts = list(dict.fromkeys(
        prompt.text for recognizer in recognizers
        for prompt in (*recognizer.prompts,
                       *(recognizer.gate.prompts if recognizer.gate is not None else ()))))
    np.savez(folder / TEXT_EMBEDDINGS, prompts=np.asarray(prompts, dtype=str),
             embeddings=embedder.embed_texts(prompts).astype(np.float32))
    ref = embedder.model_ref
    preprocess = embedder.preprocess_config
    manifest = {
        "format": BUNDLE_FORMAT, "identity": model_identity(embedder.spec),
        "model_ref": {"name": ref.name, "pretrained": ref.pretrained,
                      "checkpoint_sha256": ref.checkpoint_sha256,
                      "weights_sha256": ref.weights_sha256},
        "embedding_dim": embedder.embedding_dim, "logit_scale": embedder.logit_scale,
        "preprocess": {"size": list(preprocess.size), "mean": list(preprocess.mean),
                       "std": list(preprocess.std), "interpolation": preprocess.interpolation,
                       "resize_mode": preprocess.resize_mode,
                       "fill_color": preprocess.fill_color},
        "parity_min_cosine": dict(parity),
        "recognizers": [recognizer.name for recognizer in recognizers],
        "prompts": len(prompts),
    }
    (folder / MANIFEST).write_text(json.dumps(manifest, indent=2) + "\n", encoding="utf-8")
    return manifest
