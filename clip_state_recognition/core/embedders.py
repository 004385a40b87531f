"""What the recognition path needs of a CLIP model, and what every encoder reports about it
(embeddings are L2-normalised, so image-text products are cosines)."""

from __future__ import annotations

import hashlib
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.model_spec import ModelRef, ModelSpec, file_sha256
from clip_state_recognition.core.preprocess import PreprocessConfig
from clip_state_recognition.core.text_cache import TextEmbeddingCache


def unit_rows(rows: ArrayLike) -> NDArray[np.float32]:
    """``rows`` as ``float32``, each scaled to unit length (a zero row stays zero)."""
    values = np.asarray(rows, dtype=np.float32)
    norms = np.maximum(np.linalg.norm(values, axis=-1, keepdims=True), 1e-12)
    return (values / norms).astype(np.float32, copy=False)


@runtime_checkable
class TextEmbedder(Protocol):
    """Anything that embeds prompt texts, caching them (a reload encodes only new prompts)."""

    def embed_texts(self, prompts: list[str]) -> NDArray[np.float32]:
        """Embed ``prompts`` into ``(N, D)`` L2-normalised rows, in order."""


class ImageEmbedder(Protocol):
    """Anything that embeds RGB frames, one at a time or in batches."""

    def embed_image(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Embed one HxWx3 uint8 RGB frame into a ``(D,)`` L2-normalised vector."""

    def embed_images(self, images: Sequence[NDArray[np.uint8]]) -> NDArray[np.float32]:
        """Embed frames into a ``(B, D)`` array of L2-normalised rows."""


class ClipLikeEmbedder(TextEmbedder, ImageEmbedder, Protocol):
    """A model that embeds both texts and frames and names itself."""

    @property
    def model_ref(self) -> ModelRef:
        """The model as recognizer and similarity files record it."""


def image_text_similarities(image_embeddings: ArrayLike,
                            text_embeddings: ArrayLike) -> NDArray[np.float64]:
    """The ``(N, T)`` float64 cosine similarities of ``(N, D)`` image and ``(T, D)`` text rows."""
    return (np.asarray(image_embeddings, dtype=np.float64)
            @ np.asarray(text_embeddings, dtype=np.float64).T)


EXPORT_FORMAT_VERSION = 1
"""Bumped whenever the exported graph changes."""


@dataclass(frozen=True)
class EncoderIdentity:
    """What a caller must know about an encoder's model before it sends a frame."""

    model_ref: ModelRef
    embedding_dim: int
    logit_scale: float
    preprocess: PreprocessConfig
    device: str = "unknown"


class IdentifiedEncoder:
    """The surface every embedder shares, from its ``_identity`` and ``_texts``."""

    _identity: EncoderIdentity
    _texts: TextEmbeddingCache

    def embed_images(self, images: Sequence[NDArray[np.uint8]]) -> NDArray[np.float32]:
        """Embed HxWx3 ``uint8`` RGB frames in one pass into L2-normalised ``(B, D)`` rows."""
        if len(images) == 0:
            return np.zeros((0, self._identity.embedding_dim), dtype=np.float32)
        return self._embed_images(images)

    def _embed_images(self, images: Sequence[NDArray[np.uint8]]) -> NDArray[np.float32]:
        raise NotImplementedError

    def embed_image(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Embed one frame into a ``(D,)`` L2-normalised vector."""
        return self.embed_images([image])[0]

    def embed_texts(self, prompts: Sequence[str]) -> NDArray[np.float32]:
        """``(N, D)`` L2-normalised embeddings of ``prompts``; only new prompts are encoded."""
        return self._texts.embed(prompts)

    @property
    def prompts_encoded(self) -> int | None:
        """How many prompts were encoded (cache hits not counted)."""
        return self._texts.prompts_encoded

    @property
    def model_ref(self) -> ModelRef:
        """The weights the embeddings come from (what recognizers made with them record)."""
        return self._identity.model_ref

    @property
    def logit_scale(self) -> float:
        """CLIP's softmax temperature, ``exp(logit_scale)``."""
        return self._identity.logit_scale

    @property
    def embedding_dim(self) -> int:
        return self._identity.embedding_dim

    @property
    def image_size(self) -> tuple[int, int]:
        """The model's input ``(height, width)``."""
        return self._identity.preprocess.size

    @property
    def preprocess_config(self) -> PreprocessConfig:
        """How frames are resized, cropped and normalised for the model."""
        return self._identity.preprocess


class LocalEncoder(IdentifiedEncoder):
    """An :class:`IdentifiedEncoder` whose image tower runs in this process."""

    _backend: str
    _precision: str
    _threads: int

    @property
    def backend(self) -> str:
        """The image encoder's backend (after a fallback; ``auto`` resolved)."""
        return self._backend

    @property
    def precision(self) -> str:
        """The precision the image encoder runs at (``fp32`` after a fallback)."""
        return self._precision

    @property
    def threads(self) -> int:
        return self._threads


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
    """The folder name of the spec's exports: 16 hex digits of the identity's digest."""
    identity = model_identity(spec)
    return hashlib.sha256(
        f"{identity}|{image_size[0]}x{image_size[1]}|v{EXPORT_FORMAT_VERSION}".encode()
    ).hexdigest()[:16]
