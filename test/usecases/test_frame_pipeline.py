"""The node's ROS-free middle: rate limit, pipeline, statistics."""

from __future__ import annotations

from types import SimpleNamespace

import numpy as np
import pytest

from clip_state_recognition.bags.image_encode import encode_compressed_fields, encode_image_fields
from clip_state_recognition.core.bank import (
    RecognizerBank,
    StabilityConfig,
    StateFilterBank,
    StateResult,
)
from clip_state_recognition.usecases.scoring import (
    FramePipeline,
    RateLimiter,
    resolve_recognizer_paths,
    results_table,
    score_embeddings,
)
from clip_state_recognition.core.image_decode import ImageFieldError
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.recognizer_file import Provenance, Recognizer
from clip_state_recognition.core.runtime_stats import (
    FaultThrottle,
    RateMeter,
    RuntimeStats,
    SequenceGaps,
)

REF = ModelRef("fake", None, None)


class MeanColourEmbedder:
    """Embeds a frame as its normalised mean colour; counts calls."""

    def __init__(self):
        self.calls = 0

    def embed_image(self, image: np.ndarray) -> np.ndarray:
        self.calls += 1
        vector = image.reshape(-1, 3).mean(axis=0) + 1.0
        return vector / np.linalg.norm(vector)

    def embed_images(self, images) -> np.ndarray:
        return np.stack([self.embed_image(image) for image in images])


def process_one(pipeline: FramePipeline, message, *, source: str | None = None):
    """One message through the pipeline as the node's one camera (``""``)."""
    batch = pipeline.process({"": message}, sources={"": source} if source else None)
    assert not batch.bad, batch.bad
    return batch.processed[""]


def recognizer(name: str, texts: list[str], weights: list[float], threshold: float):
    return Recognizer.from_arrays(name=name, texts=texts, weights=weights,
                                  polarity=[1 if w >= 0 else -1 for w in weights],
                                  threshold=threshold, model=REF,
                                  provenance=Provenance(method="ALL", fitted=True))


PROMPTS = {"red": np.array([1.0, 0.0, 0.0]), "green": np.array([0.0, 1.0, 0.0]),
           "blue": np.array([0.0, 0.0, 1.0])}


def bank(*recognizers: Recognizer) -> RecognizerBank:
    return RecognizerBank(list(recognizers), PROMPTS)


def solid(colour: tuple[int, int, int]) -> SimpleNamespace:
    image = np.zeros((4, 6, 3), np.uint8)
    image[:] = colour
    return SimpleNamespace(**encode_image_fields(image, "bgr8", row_padding=2))


def test_rate_limiter_spaces_frames():
    limiter = RateLimiter(4.0)
    assert limiter.delay(10.0) == 0.0
    limiter.started(10.0)
    assert limiter.delay(10.1) == pytest.approx(0.15)
    assert limiter.delay(10.3) == 0.0
    limiter.max_rate_hz = 0.0
    assert limiter.delay(10.01) == 0.0


def test_pipeline_embeds_once_and_scores_every_recognizer():
    embedder = MeanColourEmbedder()
    red_minus_blue = recognizer("reddish", ["red", "blue"], [1.0, -1.0], 0.0)
    green = recognizer("greenish", ["green"], [1.0], 0.5)
    pipeline = FramePipeline(embedder, bank(red_minus_blue, green))
    frame = process_one(pipeline, solid((200, 10, 10)), source="/camera")
    assert embedder.calls == 1
    assert [result.name for result in frame.results] == ["reddish", "greenish"]
    assert frame.states == (True, False)
    both = bank(red_minus_blue, green)
    expected = both.evaluate_batch(embedder.embed_images(
        [np.full((4, 6, 3), (200, 10, 10), np.uint8)]))[0] - both.thresholds
    assert [r.margin for r in frame.results] == pytest.approx(expected.tolist())
    assert frame.shape == (4, 6)
    table = results_table(frame.results, frame.states)
    assert table["reddish"]["state"] is True and "threshold" in table["greenish"]


def test_scoring_gives_named_decisions_with_margins():
    red_minus_green = recognizer("door_open", ["red", "green"], [1.0, -1.0], 0.1)
    blue = recognizer("light_on", ["blue"], [1.0], 0.5)
    frame = score_embeddings(np.array([[0.8, 0.2, 0.3]]), bank=bank(red_minus_green, blue),
                             filters=StateFilterBank())[0]
    assert [r.name for r in frame.results] == ["door_open", "light_on"]
    assert frame.results[0] == StateResult("door_open", True, pytest.approx(0.3),
                                           0.1, pytest.approx(0.2))
    assert frame.results[1].state is False
    assert frame.results[1].margin == pytest.approx(0.3 - 0.5)


def test_pipeline_decodes_compressed_messages_too():
    image = np.full((8, 8, 3), (10, 10, 220), np.uint8)
    message = SimpleNamespace(**encode_compressed_fields(image, "png"))
    pipeline = FramePipeline(MeanColourEmbedder(),
                             bank(recognizer("bluish", ["blue", "red"], [1.0, -1.0], 0.0)))
    assert process_one(pipeline, message).states == (True,)


def test_bad_message_is_set_aside_and_leaves_the_states_alone():
    pipeline = FramePipeline(MeanColourEmbedder(),
                             bank(recognizer("reddish", ["red", "blue"], [1.0, -1.0], 0.0)))
    pipeline.configure_stability(StabilityConfig(consecutive_frames=2))
    assert process_one(pipeline, solid((200, 0, 0))).states == (True,)
    broken = solid((0, 0, 200))
    broken.step += 1
    batch = pipeline.process({"": broken}, sources={"": "/camera"})
    assert batch.processed == {}
    error = batch.bad[""]
    assert isinstance(error, ImageFieldError)
    assert error.field == "data" and "/camera" in str(error)
    assert process_one(pipeline, solid((0, 0, 200))).states == (True,)
    assert process_one(pipeline, solid((0, 0, 200))).states == (False,)


def test_swapping_the_bank_changes_the_recognizers_of_the_next_frame():
    pipeline = FramePipeline(MeanColourEmbedder(),
                             bank(recognizer("reddish", ["red"], [1.0], 0.0)))
    pipeline.swap_bank(bank(recognizer("greenish", ["green"], [1.0], 0.0),
                            recognizer("bluish", ["blue"], [1.0], 0.0)))
    assert [r.name for r in process_one(pipeline, solid((1, 2, 3))).results] == ["greenish",
                                                                            "bluish"]


def test_swapping_the_embedder_embeds_the_next_frame_with_it_and_reuses_nothing_old():
    old, new = MeanColourEmbedder(), MeanColourEmbedder()
    pipeline = FramePipeline(old, bank(recognizer("reddish", ["red"], [1.0], 0.0)))
    frame = solid((200, 0, 0))
    assert not process_one(pipeline, frame).reused
    assert process_one(pipeline, frame).reused and old.calls == 1
    pipeline.swap_embedder(new)
    again = process_one(pipeline, frame)
    assert not again.reused and (old.calls, new.calls) == (1, 1)
    assert process_one(pipeline, frame).reused and new.calls == 1


def test_stats_account_for_every_message():
    stats = RuntimeStats()
    result = score_embeddings(np.array([[1.0, 0.0, 0.0]]), filters=StateFilterBank(),
                              bank=bank(recognizer("reddish", ["red"], [1.0], 0.0)))[0].results
    for index in range(2, 10):  # 8 taken, 2 skipped before the one at 4.0
        stats.record_received(float(index), skipped=2 if index == 4 else 0)
    stats.record_dropped()  # one of the taken ones was replaced before processing
    for _ in range(3):
        stats.record_bad("encoding")
    stats.record_bad("data")
    stats.record_failed()
    for index in range(2):
        stats.record_processed(10.0 + index, received_at=9.9 + index, compute_s=0.05,
                               results=result, states=[True])
    snapshot = stats.snapshot(12.0)
    assert snapshot.received == 10
    assert snapshot.processed + snapshot.bad + snapshot.failed + snapshot.dropped == 10
    assert snapshot.bad_by_field == {"encoding": 3, "data": 1}
    assert snapshot.latency_median_ms == pytest.approx(100.0)
    assert snapshot.last_input_age_s == pytest.approx(3.0)
    assert snapshot.recognizers[0].name == "reddish" and snapshot.recognizers[0].state
    assert snapshot.recognizers[0].age_s == pytest.approx(1.0)
    stats.forget_recognizers_except([])
    assert stats.snapshot(12.0).recognizers == ()


def test_rate_meter_and_fault_throttle():
    meter = RateMeter(window_s=5.0)
    for index in range(11):
        meter.record(index * 0.1)
    assert meter.rate(1.0) == pytest.approx(10.0)
    meter.record(1.5, count=5)
    assert meter.rate(1.5) == pytest.approx(15 / 1.5)
    assert meter.rate(100.0) == 0.0


def test_sequence_gaps_count_messages_never_taken():
    gaps = SequenceGaps()
    assert gaps.skipped(7) == 0  # nothing to compare with yet
    assert gaps.skipped(8) == 0
    assert gaps.skipped(12) == 3
    assert gaps.skipped(2) == 0  # the publisher restarted
    assert gaps.skipped(4) == 1
    assert gaps.skipped(None) == 0 and gaps.skipped(6) == 0  # unknown, then a fresh start
    assert gaps.skipped(SequenceGaps.UNSUPPORTED) == 0 and gaps.skipped(9) == 0
    gaps.reset()
    assert gaps.skipped(20) == 0 and gaps.skipped(21) == 0
    throttle = FaultThrottle(period_s=5.0)
    assert throttle.should_report("bad:encoding", 0.0) == (True, 0)
    assert throttle.should_report("bad:encoding", 1.0) == (False, 0)
    assert throttle.should_report("bad:data", 1.0) == (True, 0)
    assert throttle.should_report("bad:encoding", 2.0) == (False, 0)
    assert throttle.should_report("bad:encoding", 6.0) == (True, 2)


def test_relative_recognizer_paths_fall_back_to_the_share_folder(tmp_path, monkeypatch):
    share = tmp_path / "share"
    (share / "recognizers" / "vit_b32").mkdir(parents=True)
    monkeypatch.chdir(tmp_path)
    (tmp_path / "local.yaml").write_text("")
    paths = resolve_recognizer_paths(["recognizers/vit_b32", "local.yaml", "missing.yaml",
                                      "/abs/file.yaml"], share_dir=share)
    assert paths[0] == share / "recognizers" / "vit_b32"
    assert paths[1].name == "local.yaml" and not paths[1].is_absolute()
    assert str(paths[2]) == "missing.yaml"
    assert str(paths[3]) == "/abs/file.yaml"


def _stabilised_filters() -> StateFilterBank:
    filters = StateFilterBank()
    filters.configure(StabilityConfig(hysteresis=0.05, consecutive_frames=3),
                      {"greenish": StabilityConfig(consecutive_frames=2)})
    return filters


def test_scoring_with_stability_gives_the_same_states_one_by_one_and_in_batches():
    rng = np.random.default_rng(7)
    colours = rng.uniform(0, 255, size=(60, 3))
    images = [np.full((4, 6, 3), colour, np.uint8) for colour in colours]
    embedder = MeanColourEmbedder()
    embeddings = np.stack([embedder.embed_image(image) for image in images])
    recognizers = bank(recognizer("reddish", ["red", "blue"], [1.0, -1.0], 0.0),
                       recognizer("greenish", ["green"], [1.0], 0.55))

    whole = score_embeddings(embeddings, bank=recognizers, filters=_stabilised_filters())
    filters = _stabilised_filters()
    in_batches = [frame for start in range(0, len(embeddings), 7)
                  for frame in score_embeddings(embeddings[start:start + 7], bank=recognizers,
                                                filters=filters)]
    pipeline = FramePipeline(embedder, recognizers)
    pipeline.configure_stability(StabilityConfig(hysteresis=0.05, consecutive_frames=3),
                                 {"greenish": StabilityConfig(consecutive_frames=2)})
    live = [pipeline.process_images({"": image})[""] for image in images]

    states = [frame.states for frame in whole]
    assert [frame.states for frame in in_batches] == states
    assert [frame.states for frame in live] == states
    raw = [tuple(result.state for result in frame.results) for frame in whole]
    assert [tuple(result.state for result in frame.results) for frame in live] == raw
    held = sum(a != b for frame_states, frame_raw in zip(states, raw)
               for a, b in zip(frame_states, frame_raw))
    assert held > 0, "the stability filters held no state: the comparison would be vacuous"
