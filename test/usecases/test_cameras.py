"""Several cameras in one node, ROS-free: camera names, one forward pass, per-camera filters."""

from __future__ import annotations

from collections.abc import Sequence
from types import SimpleNamespace

import numpy as np
import pytest

from clip_state_recognition.bags.image_encode import encode_image_fields
from clip_state_recognition.core.bank import RecognizerBank, StabilityConfig
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.recognizer_file import Provenance, Recognizer
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.usecases.cameras import CameraTopic, parse_camera_topics
from clip_state_recognition.usecases.scoring import FramePipeline

REF = ModelRef("fake", None, None)
PROMPTS = {"red": np.array([1.0, 0.0, 0.0]), "green": np.array([0.0, 1.0, 0.0])}


class BatchCountingEmbedder:
    """Embeds a frame as its normalised mean colour; records every forward pass's size."""

    def __init__(self) -> None:
        self.passes: list[int] = []

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        self.passes.append(len(images))
        vectors = np.stack([image.reshape(-1, 3).mean(axis=0) + 1.0 for image in images])
        return vectors / np.linalg.norm(vectors, axis=1, keepdims=True)

    def embed_image(self, image: np.ndarray) -> np.ndarray:
        return self.embed_images([image])[0]


def red_bank() -> RecognizerBank:
    recognizer = Recognizer.from_arrays(
        name="red", texts=["red", "green"], weights=[1.0, -1.0], polarity=[1, -1],
        threshold=0.0, model=REF, provenance=Provenance(method="ALL", fitted=True))
    return RecognizerBank([recognizer], PROMPTS)


def image(colour: tuple[int, int, int]) -> np.ndarray:
    frame = np.zeros((4, 6, 3), np.uint8)
    frame[:] = colour
    return frame


def message(colour: tuple[int, int, int]) -> SimpleNamespace:
    return SimpleNamespace(**encode_image_fields(image(colour), "bgr8"))


RED, GREEN = (200, 10, 10), (10, 200, 10)


def test_camera_names_come_from_the_first_segment_or_are_given():
    assert parse_camera_topics(["/front/image_raw", "rear:/camera2/image", "image"]) == (
        CameraTopic("front", "/front/image_raw"), CameraTopic("rear", "/camera2/image"),
        CameraTopic("image", "image"))
    assert parse_camera_topics([]) == ()


@pytest.mark.parametrize(("entries", "says"), [
    (["/head/left", "/head/right"], "left:/head/left"),
    (["a:/x", "b:/x"], "listed twice"),
    (["9cam:/x"], "not a topic token"),
    (["front:"], "names no topic"),
])
def test_ambiguous_or_invalid_cameras_are_refused_with_the_fix(entries, says):
    with pytest.raises(ClipStateError, match="image_topics") as raised:
        parse_camera_topics(entries)
    assert says in str(raised.value)


def test_waiting_frames_of_all_cameras_go_through_one_forward_pass():
    embedder = BatchCountingEmbedder()
    pipeline = FramePipeline(embedder, red_bank(), cameras=["front", "rear"])
    scored = pipeline.process({"front": message(RED), "rear": message(GREEN)}).processed
    assert embedder.passes == [2]
    assert scored["front"].states == (True,) and scored["rear"].states == (False,)


def test_each_camera_publishes_what_a_single_camera_pipeline_would():
    frames = {"front": [RED, GREEN, RED, RED, GREEN, GREEN],
              "rear": [GREEN, GREEN, RED, GREEN, RED, RED]}
    stability = StabilityConfig(hysteresis=0.0, consecutive_frames=2)
    batched = FramePipeline(BatchCountingEmbedder(), red_bank(), cameras=list(frames))
    batched.configure_stability(stability)
    singles = {camera: FramePipeline(BatchCountingEmbedder(), red_bank())
               for camera in frames}
    for single in singles.values():
        single.configure_stability(stability)
    for step in range(6):
        batch = batched.process({camera: message(colours[step])
                                 for camera, colours in frames.items()})
        for camera, single in singles.items():
            expected = single.process({"": message(frames[camera][step])}).processed[""]
            assert batch.processed[camera].states == expected.states
            assert batch.processed[camera].results == expected.results


def test_a_malformed_frame_on_one_camera_leaves_the_other_untouched():
    embedder = BatchCountingEmbedder()
    pipeline = FramePipeline(embedder, red_bank(), cameras=["front", "rear"])
    broken = message(RED)
    broken.encoding = "no-such-encoding"
    batch = pipeline.process({"front": broken, "rear": message(RED)},
                             sources={"front": "/front/image", "rear": "/rear/image"})
    assert set(batch.bad) == {"front"} and "/front/image" in str(batch.bad["front"])
    assert batch.processed["rear"].states == (True,)
    assert embedder.passes == [1]
    assert pipeline.process({"front": broken}).processed == {}
    assert embedder.passes == [1]


def test_swapping_the_bank_and_stability_reaches_every_camera():
    pipeline = FramePipeline(BatchCountingEmbedder(), red_bank(), cameras=["a", "b"])
    pipeline.configure_stability(StabilityConfig(hysteresis=0.0, consecutive_frames=3))
    first = pipeline.process({"a": message(RED), "b": message(RED)})
    assert first.processed["a"].states == first.processed["b"].states == (True,)
    flip = pipeline.process({"a": message(GREEN), "b": message(GREEN)})
    assert flip.processed["a"].states == (True,) and flip.processed["b"].states == (True,)
    pipeline.swap_bank(RecognizerBank([], PROMPTS))
    assert pipeline.process({"a": message(GREEN)}).processed["a"].results == ()
