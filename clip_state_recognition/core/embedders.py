"""What the recognition path needs of a CLIP model: protocols for text and image embedders.

``ClipEmbedder`` (:mod:`clip_state_recognition.core.embedding`) implements both; tests and
benchmarks pass small stand-ins. Every embedding is L2-normalised, so products of image and
text embeddings are cosine similarities.
"""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, runtime_checkable

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.model_spec import ModelRef


def unit_rows(rows: ArrayLike) -> NDArray[np.float32]:
    """``rows`` as ``float32``, each scaled to unit length (a zero row stays zero)."""
    values = np.asarray(rows, dtype=np.float32)
    norms = np.maximum(np.linalg.norm(values, axis=-1, keepdims=True), 1e-12)
    return (values / norms).astype(np.float32, copy=False)


@runtime_checkable
class TextEmbedder(Protocol):
    """Anything that embeds prompt texts (e.g. ``ClipEmbedder``).

    ``embed_texts`` returns an ``(N, D)`` array of L2-normalised text embeddings, one row per
    prompt, in order. Implementations are expected to cache, so rebuilding a bank after a
    reload only encodes the new prompts.
    """

    def embed_texts(self, prompts: list[str]) -> NDArray[np.float32]:
        """Embed ``prompts`` into an ``(N, D)`` array."""


class ImageEmbedder(Protocol):
    """Anything that embeds RGB frames (e.g. ``ClipEmbedder``): one at a time or in batches."""

    def embed_image(self, image: NDArray[np.uint8]) -> NDArray[np.float32]:
        """Embed one HxWx3 uint8 RGB frame into a ``(D,)`` L2-normalised vector."""

    def embed_images(self, images: Sequence[NDArray[np.uint8]]) -> NDArray[np.float32]:
        """Embed frames into a ``(B, D)`` array of L2-normalised rows."""


class ClipLikeEmbedder(TextEmbedder, ImageEmbedder, Protocol):
    """A model that embeds both texts and frames and names itself (``ClipEmbedder``)."""

    @property
    def model_ref(self) -> ModelRef:
        """The model as recognizer and similarity files record it."""


def image_text_similarities(image_embeddings: ArrayLike,
                            text_embeddings: ArrayLike) -> NDArray[np.float64]:
    """The ``(N, T)`` cosine similarities of ``(N, D)`` image and ``(T, D)`` text embeddings.

    The one place the image-text product is computed (in float64), for the live bank,
    ``clip-state embed``, the fixture's measurements and the benchmarks alike.
    """
    return (np.asarray(image_embeddings, dtype=np.float64)
            @ np.asarray(text_embeddings, dtype=np.float64).T)
