"""A bank of recognizers scored together: one matrix product per frame (METHOD.md section 1).

The unique prompts of every recognizer are stacked into a ``U x D`` matrix ``P`` of text
embeddings, and the weights into an ``R x U`` matrix ``W`` whose rows are divided by
``sum |w|``. For a frame embedding ``v`` the scores of all R recognizers are
``W @ (P @ v)``, equal to :func:`clip_state_recognition.core.method.scores` of each recognizer
on its own similarities. The view gates of the recognizers that have one
(:class:`~clip_state_recognition.core.recognizer_file.Gate`) are further rows of ``W``, so a
frame's states and gates come from the same one product (:meth:`RecognizerBank.evaluate_gated`).
"""

from __future__ import annotations

from collections.abc import Mapping, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.embedders import TextEmbedder, image_text_similarities
from clip_state_recognition.errors import ClipStateError, RecognizerFileError
from clip_state_recognition.core.recognizer_file import Recognizer


@dataclass(frozen=True)
class StateResult:
    """One recognizer's decision on one frame.

    Attributes:
        name: The recognizer's name.
        state: Whether the state is true (``score > threshold``).
        score: ``e``, the weighted similarity score.
        threshold: ``C_thre``.
        margin: ``score - threshold`` (positive when the state is true).
    """

    name: str
    state: bool
    score: float
    threshold: float
    margin: float


class RecognizerBank:
    """Recognizers with their prompt embeddings stacked for one product per frame.

    Frame embeddings are expected L2-normalised (as ``ClipEmbedder.embed_images`` returns
    them), so that ``P @ v`` are cosine similarities; the bank does not renormalise.
    """

    def __init__(
        self,
        recognizers: Sequence[Recognizer],
        prompt_embeddings: Mapping[str, ArrayLike] | ArrayLike,
        *,
        prompt_texts: Sequence[str] | None = None,
    ):
        """Stack the recognizers.

        Args:
            recognizers: The recognizers, in the order of :attr:`names` (names unique).
            prompt_embeddings: Either a mapping from prompt text to its ``(D,)`` embedding,
                or a ``(K, D)`` matrix whose rows belong to ``prompt_texts``. Every prompt of
                every recognizer must be present; extra entries are ignored.
            prompt_texts: The texts of the rows of a ``prompt_embeddings`` matrix.

        Raises:
            RecognizerFileError: if a prompt has no embedding or two recognizers share a
                name.
            ClipStateError: if the embeddings are not one ``(D,)`` finite vector each.
        """
        self._recognizers = tuple(recognizers)
        lookup = _embedding_lookup(prompt_embeddings, prompt_texts)
        names: list[str] = []
        for recognizer in self._recognizers:
            if recognizer.name in names:
                raise RecognizerFileError(
                    f"two recognizers are named '{recognizer.name}'; names must be unique",
                    path=recognizer.source, field="name")
            names.append(recognizer.name)
        self._names = tuple(names)
        column: dict[str, int] = {}
        gated = [(index, recognizer.gate) for index, recognizer in enumerate(self._recognizers)
                 if recognizer.gate is not None]
        for recognizer in self._recognizers:
            gate_prompts = recognizer.gate.prompts if recognizer.gate is not None else ()
            for prompt in (*recognizer.prompts, *gate_prompts):
                if prompt.text not in lookup:
                    raise RecognizerFileError(
                        f"no embedding for prompt '{prompt.text}' of recognizer "
                        f"'{recognizer.name}'; embed every prompt of the bank (use "
                        "RecognizerBank.build with an embedder)",
                        path=recognizer.source, field="prompts")
                column.setdefault(prompt.text, len(column))
        self._prompt_texts = tuple(column)
        self._prompt_matrix = _stack(self._prompt_texts, lookup)
        rows = [(recognizer.texts, recognizer.weights) for recognizer in self._recognizers]
        rows += [(gate.texts, gate.weights) for _, gate in gated]
        self._weight_matrix = np.zeros((len(rows), len(column)), dtype=np.float64)
        for row, (texts, weights) in enumerate(rows):
            indices = [column[text] for text in texts]
            self._weight_matrix[row, indices] = weights / np.abs(weights).sum()
        self._thresholds = np.array([r.threshold for r in self._recognizers], dtype=np.float64)
        self._gate_columns = np.array([index for index, _ in gated], dtype=np.int64)
        self._gate_thresholds = np.array([gate.threshold for _, gate in gated], dtype=np.float64)

    @classmethod
    def build(cls, recognizers: Sequence[Recognizer], embedder: TextEmbedder) -> RecognizerBank:
        """Embed every unique prompt once with ``embedder`` and stack the recognizers.

        Args:
            recognizers: The recognizers.
            embedder: Any object with ``embed_texts(list[str]) -> (N, D)``.

        Raises:
            ClipStateError: if the embedder returns the wrong shape (or raises itself).
        """
        texts: dict[str, None] = {}
        for recognizer in recognizers:
            texts.update(dict.fromkeys(recognizer.texts))
            if recognizer.gate is not None:
                texts.update(dict.fromkeys(recognizer.gate.texts))
        unique = list(texts)
        if not unique:
            return cls(recognizers, {})
        embeddings = np.asarray(embedder.embed_texts(unique))
        if embeddings.ndim != 2 or embeddings.shape[0] != len(unique):
            raise ClipStateError(
                f"the text embedder returned shape {embeddings.shape} for {len(unique)} "
                "prompts; expected (N, D)")
        return cls(recognizers, embeddings, prompt_texts=unique)

    @property
    def names(self) -> tuple[str, ...]:
        """The recognizer names, in score order."""
        return self._names

    @property
    def recognizers(self) -> tuple[Recognizer, ...]:
        """The recognizers, in score order."""
        return self._recognizers

    @property
    def prompt_texts(self) -> tuple[str, ...]:
        """The unique prompts, in column order of :meth:`similarities`."""
        return self._prompt_texts

    @property
    def prompt_matrix(self) -> NDArray[np.float64]:
        """``P``, the ``U x D`` stacked prompt embeddings (read-only view)."""
        view = self._prompt_matrix.view()
        view.flags.writeable = False
        return view

    @property
    def gated(self) -> tuple[bool, ...]:
        """Per recognizer (in :attr:`names` order), whether it has a view gate."""
        has_gate = set(self._gate_columns.tolist())
        return tuple(index in has_gate for index in range(len(self._recognizers)))

    @property
    def weight_matrix(self) -> NDArray[np.float64]:
        """``W``: the ``R`` recognizers' weights, then their ``G`` gates', each row divided by
        its ``sum |w|`` (``(R + G) x U``, read-only)."""
        view = self._weight_matrix.view()
        view.flags.writeable = False
        return view

    @property
    def thresholds(self) -> NDArray[np.float64]:
        """The ``R`` thresholds (read-only)."""
        view = self._thresholds.view()
        view.flags.writeable = False
        return view

    @property
    def embedding_dim(self) -> int | None:
        """``D``, or ``None`` for a bank with no prompts."""
        return None if self._prompt_matrix.shape[0] == 0 else self._prompt_matrix.shape[1]

    def __len__(self) -> int:
        return len(self._recognizers)

    def similarities(self, embeddings: ArrayLike) -> NDArray[np.float64]:
        """Cosine similarities ``(B, U)`` of image embeddings ``(B, D)`` to the prompts."""
        batch = self._check_batch(embeddings)
        return image_text_similarities(batch, self._prompt_matrix)

    def evaluate_batch(self, embeddings: ArrayLike) -> NDArray[np.float64]:
        """The ``(B, R)`` scores of ``(B, D)`` image embeddings."""
        return self.evaluate_gated(embeddings)[0]

    def evaluate_gated(self, embeddings: ArrayLike
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
        """The ``(B, R)`` scores and ``(B, R)`` gate margins of ``(B, D)`` image embeddings.

        Both come from one product. A gate margin is the gate's score minus its threshold
        (positive: the object is in view); NaN for a recognizer without a gate.
        """
        products = self.similarities(embeddings) @ self._weight_matrix.T
        count = len(self._recognizers)
        gate_margins = np.full((products.shape[0], count), np.nan, dtype=np.float64)
        gate_margins[:, self._gate_columns] = products[:, count:] - self._gate_thresholds
        return products[:, :count], gate_margins

    def _check_batch(self, embeddings: ArrayLike) -> NDArray[np.float64]:
        batch = np.asarray(embeddings, dtype=np.float64)
        if batch.ndim != 2:
            raise ClipStateError(
                f"image embeddings must be a (B, D) matrix, got shape {batch.shape}")
        dim = self.embedding_dim
        if dim is not None and batch.shape[1] != dim:
            raise ClipStateError(
                f"image embeddings have dimension {batch.shape[1]} but the prompts were "
                f"embedded with dimension {dim}: image and text must come from the same model")
        if dim is None:
            return np.zeros((batch.shape[0], 0), dtype=np.float64)
        return batch


def _embedding_lookup(
    prompt_embeddings: Mapping[str, ArrayLike] | ArrayLike,
    prompt_texts: Sequence[str] | None,
) -> Mapping[str, ArrayLike]:
    if isinstance(prompt_embeddings, Mapping):
        if prompt_texts is not None:
            raise ClipStateError("prompt_texts is only used with an embedding matrix")
        return prompt_embeddings
    matrix = np.asarray(prompt_embeddings)
    if prompt_texts is None:
        raise ClipStateError("an embedding matrix needs prompt_texts naming its rows")
    if matrix.ndim != 2 or matrix.shape[0] != len(prompt_texts):
        raise ClipStateError(
            f"embedding matrix of shape {matrix.shape} does not match {len(prompt_texts)} "
            "prompt texts; expected (len(prompt_texts), D)")
    return {text: matrix[index] for index, text in enumerate(prompt_texts)}


def _stack(texts: Sequence[str], lookup: Mapping[str, ArrayLike]) -> NDArray[np.float64]:
    if not texts:
        return np.zeros((0, 0), dtype=np.float64)
    rows = [np.asarray(lookup[text], dtype=np.float64) for text in texts]
    dim = rows[0].shape
    for text, row in zip(texts, rows):
        if row.ndim != 1 or row.shape != dim or row.size == 0:
            raise ClipStateError(
                f"embedding of prompt '{text}' has shape {row.shape}; every prompt embedding "
                f"must be a vector of the same dimension {dim}")
        if not np.all(np.isfinite(row)):
            raise ClipStateError(f"embedding of prompt '{text}' contains NaN or infinity")
    return np.stack(rows)
