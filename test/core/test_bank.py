"""The recognizer bank scores every recognizer with one product and equals method.scores."""

from __future__ import annotations

import zlib

import numpy as np
import pytest

from clip_state_recognition.core import method
from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedders import TextEmbedder
from clip_state_recognition.errors import ClipStateError, RecognizerFileError
from clip_state_recognition.core.recognizer_file import ModelRef, Prompt, Provenance, Recognizer

MODEL = ModelRef("ViT-B-32", "openai")
DIM = 16


def unit_rows(matrix: np.ndarray) -> np.ndarray:
    return matrix / np.linalg.norm(matrix, axis=-1, keepdims=True)


class CountingEmbedder:
    """Deterministic fake text embedder that records what it was asked to embed."""

    def __init__(self, dim: int = DIM):
        self.dim = dim
        self.calls: list[list[str]] = []

    def embed_texts(self, prompts: list[str]) -> np.ndarray:
        self.calls.append(list(prompts))
        rows = [np.random.default_rng(zlib.crc32(text.encode())).normal(size=self.dim)
                for text in prompts]
        return unit_rows(np.array(rows, dtype=np.float32))


def make_recognizer(name: str, texts: list[str], weights: list[float],
                    threshold: float = 0.0) -> Recognizer:
    prompts = tuple(Prompt(text, 1 if weight >= 0 else -1, weight)
                    for text, weight in zip(texts, weights))
    return Recognizer(name=name, description="", prompts=prompts, threshold=threshold,
                      model=MODEL, provenance=Provenance("OPT-2", fitted=True))


def test_fifty_recognizers_sharing_prompts_match_method_scores() -> None:
    rng = np.random.default_rng(0)
    vocabulary = [f"prompt {index}" for index in range(30)]
    recognizers = []
    for index in range(50):
        chosen = rng.choice(len(vocabulary), size=rng.integers(1, 12), replace=False)
        weights = rng.uniform(-1, 1, size=chosen.size).round(3)
        weights[0] = 0.5
        recognizers.append(make_recognizer(f"state_{index}", [vocabulary[i] for i in chosen],
                                           list(weights), threshold=float(rng.normal(0, .01))))
    embedder = CountingEmbedder()
    bank = RecognizerBank.build(recognizers, embedder)
    used = {text for recognizer in recognizers for text in recognizer.texts}
    assert len(bank.prompt_texts) == len(used) <= len(vocabulary)
    assert bank._weight_matrix.shape == (50, len(used))
    assert embedder.calls == [list(bank.prompt_texts)]

    frames = unit_rows(rng.normal(size=(7, DIM)))
    sims = bank.similarities(frames)
    batch_scores = bank.evaluate_batch(frames)
    assert batch_scores.shape == (7, 50)
    column = {text: index for index, text in enumerate(bank.prompt_texts)}
    for row, recognizer in enumerate(recognizers):
        own = sims[:, [column[text] for text in recognizer.texts]]
        expected = method.scores(own, recognizer.weights)
        np.testing.assert_allclose(batch_scores[:, row], expected, rtol=0, atol=1e-12)
    np.testing.assert_allclose(np.abs(bank._weight_matrix).sum(axis=1), 1.0)


def test_matrix_form_and_rebuild_only_embeds_new_prompts_with_a_caching_embedder() -> None:
    class CachingEmbedder(CountingEmbedder):
        def __init__(self) -> None:
            super().__init__()
            self.cache: dict[str, np.ndarray] = {}
            self.encoded: list[str] = []

        def embed_texts(self, prompts: list[str]) -> np.ndarray:
            new = [text for text in prompts if text not in self.cache]
            if new:
                self.encoded.extend(new)
                for text, row in zip(new, super().embed_texts(new)):
                    self.cache[text] = row
            return np.stack([self.cache[text] for text in prompts])

    embedder = CachingEmbedder()
    assert isinstance(embedder, TextEmbedder)
    first = make_recognizer("a_state", ["x", "y"], [1.0, -1.0])
    RecognizerBank.build([first], embedder)
    second = make_recognizer("b_state", ["y", "z"], [0.5, -0.5])
    bank = RecognizerBank.build([first, second], embedder)
    assert embedder.encoded == ["x", "y", "z"]
    same = RecognizerBank([first, second], np.stack([embedder.cache[t] for t in "xyz"]),
                          prompt_texts=["x", "y", "z"])
    frame = unit_rows(np.arange(DIM, dtype=float) + 1.0)[np.newaxis, :]
    np.testing.assert_allclose(bank.evaluate_batch(frame), same.evaluate_batch(frame))


def test_missing_embedding_duplicate_name_and_wrong_dimension_are_rejected() -> None:
    door = make_recognizer("door_open", ["an open door", "a closed door"], [1.0, -1.0])
    with pytest.raises(RecognizerFileError, match="no embedding for prompt 'a closed door'"):
        RecognizerBank([door], {"an open door": np.ones(4)})
    with pytest.raises(RecognizerFileError, match="'door_open'.*unique"):
        RecognizerBank([door, door], {"an open door": np.ones(4), "a closed door": np.ones(4)})
    bank = RecognizerBank([door], {"an open door": np.ones(4), "a closed door": np.ones(4)})
    with pytest.raises(ClipStateError, match="dimension 3 .* dimension 4"):
        bank.evaluate_batch(np.ones((1, 3)))


def test_empty_bank_scores_nothing() -> None:
    bank = RecognizerBank.build([], CountingEmbedder())
    assert bank.evaluate_batch(np.ones((2, DIM))).shape == (2, 0)
