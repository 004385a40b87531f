"""The shared prompt -> text-embedding cache: each prompt encoded once, rows in asked order."""

from __future__ import annotations

import threading
import time

import numpy as np
import pytest

from clip_state_recognition.core.text_cache import TextEmbeddingCache


class _Encoder:
    """Embeds a prompt as a unit vector on the axis of its length (mod 4), recording calls."""

    def __init__(self, *, delay_s: float = 0.0):
        self.calls: list[list[str]] = []
        self._delay_s = delay_s

    def __call__(self, prompts: list[str]) -> np.ndarray:
        self.calls.append(list(prompts))
        time.sleep(self._delay_s)
        rows = np.zeros((len(prompts), 4), dtype=np.float32)
        rows[np.arange(len(prompts)), [len(prompt) % 4 for prompt in prompts]] = 1.0
        return rows


def test_only_new_prompts_are_encoded_in_batches_and_answered_in_order():
    encoder = _Encoder()
    cache = TextEmbeddingCache(encoder, embedding_dim=4, batch_size=2)
    first = cache.embed(["a", "bb", "a", "ccc"])
    assert encoder.calls == [["a", "bb"], ["ccc"]]
    assert first.shape == (4, 4) and first.dtype == np.float32
    assert np.array_equal(first[0], first[2])
    again = cache.embed(["ccc", "dddd", "a"])
    assert encoder.calls[2:] == [["dddd"]]
    assert np.array_equal(again[[0, 2]], first[[3, 0]])
    assert cache.prompts_encoded == 4
    assert cache.prompts == ("a", "bb", "ccc", "dddd")
    assert cache.embed([]).shape == (0, 4)


def test_without_a_batch_size_all_new_prompts_go_in_one_call():
    encoder = _Encoder()
    cache = TextEmbeddingCache(encoder, embedding_dim=4)
    cache.embed([f"prompt {index}" for index in range(300)])
    assert [len(call) for call in encoder.calls] == [300]


def test_given_rows_are_answered_without_encoding_and_a_failed_encode_caches_nothing():
    def refuse(prompts: list[str]) -> np.ndarray:
        raise LookupError(f"not stored: {prompts}")

    stored = {"an open door": np.ones(4, dtype=np.float32) / 2}
    cache = TextEmbeddingCache(refuse, embedding_dim=4, rows=stored)
    assert np.array_equal(cache.embed(["an open door"]), [stored["an open door"]])
    with pytest.raises(LookupError, match="a closed door"):
        cache.embed(["an open door", "a closed door"])
    assert cache.prompts == ("an open door",)
    assert cache.prompts_encoded == 0


def test_threads_asking_for_the_same_new_prompt_encode_it_once():
    encoder = _Encoder(delay_s=0.05)
    cache = TextEmbeddingCache(encoder, embedding_dim=4)
    threads = [threading.Thread(target=cache.embed, args=(["an open door"],))
               for _ in range(4)]
    for thread in threads:
        thread.start()
    for thread in threads:
        thread.join()
    assert encoder.calls == [["an open door"]]
    assert cache.prompts_encoded == 1
