"""Stability settings and recognizer reloads while frames stream through the pipeline.

The node changes the stability filters from its parameter and service threads while the
inference thread scores frames (and adds a filter for every newly loaded recognizer). Every
change goes through :meth:`FramePipeline.configure_stability`, which takes the pipeline's
lock; without it the filters are reconfigured while a frame inserts into them ("dictionary
changed size during iteration") and frames are scored with half-applied settings.
"""

from __future__ import annotations

import sys
import threading
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager

import numpy as np

from clip_state_recognition.core.bank import RecognizerBank, StabilityConfig
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.recognizer_file import Provenance, Recognizer
from clip_state_recognition.usecases.scoring import FramePipeline

REF = ModelRef("fake", None, None)
PROMPTS = {"red": np.array([1.0, 0.0, 0.0]), "green": np.array([0.0, 1.0, 0.0])}
RECOGNIZERS_PER_SET = 200
RUN_S = 3.0
"""How long the three threads race (the unlocked version fails within a few milliseconds)."""


class RedEmbedder:
    """Every frame is pure red: every recognizer below scores 1 against a threshold of 0."""

    def embed_images(self, images) -> np.ndarray:  # fixed answer
        return np.tile([1.0, 0.0, 0.0], (len(images), 1))


def recognizer_set(prefix: str) -> RecognizerBank:
    recognizers = [Recognizer.from_arrays(name=f"{prefix}{index}", texts=["red", "green"],
                                          weights=[1.0, -1.0], polarity=[1, -1],
                                          threshold=0.0, model=REF,
                                          provenance=Provenance(method="ALL", fitted=True))
                   for index in range(RECOGNIZERS_PER_SET)]
    return RecognizerBank(recognizers, PROMPTS)


@contextmanager
def frequent_thread_switches() -> Iterator[None]:
    """Let the interpreter switch threads every microsecond (as a loaded robot PC might)."""
    before = sys.getswitchinterval()
    sys.setswitchinterval(1e-6)
    try:
        yield
    finally:
        sys.setswitchinterval(before)


def run_concurrently(jobs: list[Callable[[], None]], *, seconds: float) -> list[BaseException]:
    """Run each job in a loop on its own thread for ``seconds``; returns what they raised."""
    stop = threading.Event()
    errors: list[BaseException] = []

    def loop(job: Callable[[], None]) -> None:
        try:
            while not stop.is_set():
                job()
        except BaseException as error:  # reported to the test
            errors.append(error)
            stop.set()

    threads = [threading.Thread(target=loop, args=(job,), daemon=True) for job in jobs]
    with frequent_thread_switches():
        for thread in threads:
            thread.start()
        deadline = time.monotonic() + seconds
        while time.monotonic() < deadline and not stop.is_set():
            time.sleep(0.01)
        stop.set()
        for thread in threads:
            thread.join(timeout=10.0)
    return errors


def test_stability_changes_and_reloads_while_frames_stream_never_break_a_frame():
    sets = [recognizer_set("a"), recognizer_set("b")]
    pipeline = FramePipeline(RedEmbedder(), sets[0])
    image = np.zeros((4, 4, 3), np.uint8)
    frames: list[int] = []
    reloads: list[int] = []
    changes: list[int] = []

    def stream_frame() -> None:
        processed = pipeline.process_images({"": image})[""]
        assert len(processed.states) == len(processed.results) == RECOGNIZERS_PER_SET
        assert all(processed.states), "a red frame must publish every state true"
        frames.append(1)

    def reload_other_set() -> None:
        pipeline.swap_bank(sets[len(reloads) % 2])
        reloads.append(1)

    def change_stability() -> None:
        count = len(changes)
        names = pipeline.bank.names
        pipeline.configure_stability(
            StabilityConfig(hysteresis=0.01 * (count % 5), consecutive_frames=1 + count % 3),
            {name: StabilityConfig(consecutive_frames=2) for name in names[::2]})
        changes.append(1)

    errors = run_concurrently([stream_frame, reload_other_set, change_stability],
                              seconds=RUN_S)
    assert not errors, f"{type(errors[0]).__name__}: {errors[0]}"
    assert frames and reloads and changes, "every thread must have run"


def test_configure_stability_applies_to_the_filters_of_every_loaded_recognizer():
    pipeline = FramePipeline(RedEmbedder(), recognizer_set("a"))
    pipeline.process_images({"": np.zeros((4, 4, 3), np.uint8)})
    pipeline.configure_stability(StabilityConfig(hysteresis=0.2),
                                 {"a1": StabilityConfig(consecutive_frames=4)})
    assert pipeline.filters[""].config_for("a0") == StabilityConfig(hysteresis=0.2)
    assert pipeline.filters[""].config_for("a1") == StabilityConfig(consecutive_frames=4)
