"""The prompt -> text-embedding cache behind every embedder's ``embed_texts``."""

from __future__ import annotations

import threading
from collections.abc import Callable, Mapping, Sequence

import numpy as np
from numpy.typing import NDArray

EncodeTexts = Callable[[list[str]], NDArray[np.float32]]


class TextEmbeddingCache:
    """L2-normalised text embeddings by prompt, each new one encoded once (``rows``: known)."""

    def __init__(self, encode: EncodeTexts, *, embedding_dim: int, batch_size: int | None = None,
                 rows: Mapping[str, NDArray[np.float32]] | None = None):
        self._encode = encode
        self._embedding_dim = embedding_dim
        self._batch_size = batch_size
        self._rows: dict[str, NDArray[np.float32]] = dict(rows or {})
        self._lock = threading.Lock()
        self._prompts_encoded = 0

    @property
    def prompts(self) -> tuple[str, ...]:
        """Every cached prompt, in the order it was first cached."""
        with self._lock:
            return tuple(self._rows)

    @property
    def prompts_encoded(self) -> int:
        """How many prompts ``encode`` has embedded."""
        return self._prompts_encoded

    def embed(self, prompts: Sequence[str]) -> NDArray[np.float32]:
        """``(N, D)`` ``float32`` embeddings of ``prompts``, encoding those not cached yet."""
        with self._lock:
            new = list(dict.fromkeys(prompt for prompt in prompts if prompt not in self._rows))
            step = self._batch_size or max(len(new), 1)
            for start in range(0, len(new), step):
                chunk = new[start:start + step]
                for prompt, row in zip(chunk, self._encode(chunk), strict=True):
                    self._rows[prompt] = row
                self._prompts_encoded += len(chunk)
            if len(prompts) == 0:
                return np.zeros((0, self._embedding_dim), dtype=np.float32)
            return np.stack([self._rows[prompt] for prompt in prompts])
