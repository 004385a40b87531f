"""Unchanged frames reuse the last embedding: the detector's bounds, and the published
states on the demo patrol and on a static camera with sensor noise, against reuse off."""

from __future__ import annotations

import cv2
import numpy as np
import pytest
import torch
from hypothesis import given, settings
from hypothesis import strategies as st

from clip_state_recognition.fixture.encoder_frames import demo_bag_frames, fixture_recognizers
from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.preprocess import (DEFAULT_REUSE_THRESHOLD, THUMBNAIL_SIZE,
                                                     FrameReuse, ReuseConfig, thumbnail)
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.fixture.families import FAMILIES, render_frame, render_scene
from clip_state_recognition.usecases.scoring import FramePipeline

torch.set_num_threads(1)
OFF = ReuseConfig(threshold=0.0)


def noisy(frame: np.ndarray, sigma: float, rng: np.random.Generator) -> np.ndarray:
    """``frame`` with Gaussian sensor noise, rounded as a camera's ADC rounds."""
    values = np.round(frame.astype(np.float32) + rng.normal(0, sigma, frame.shape))
    return np.clip(values, 0, 255).astype(np.uint8)


@pytest.fixture(scope="module")
def embedder() -> ClipEmbedder:
    return ClipEmbedder(ModelSpec.fixture(), device="cpu", threads=1)


@pytest.fixture(scope="module")
def bank(embedder: ClipEmbedder) -> RecognizerBank:
    return RecognizerBank.build(fixture_recognizers(), embedder)


def published(embedder: ClipEmbedder, bank: RecognizerBank, frames: list[np.ndarray],
              reuse: ReuseConfig) -> tuple[list[tuple[bool | None, ...]], int]:
    pipeline = FramePipeline(embedder, bank, reuse=reuse)
    outcomes = [pipeline.process_images({"": frame})[""] for frame in frames]
    return [outcome.states for outcome in outcomes], sum(item.reused for item in outcomes)


def test_the_default_threshold_lies_between_sensor_noise_and_a_patrol_step():
    rng = np.random.default_rng(0)
    scene = render_frame("room_door", True, seed=5)
    base = thumbnail(scene)
    noise = max(float(np.mean(np.abs(thumbnail(noisy(scene, 4.0, rng)) - base)))
                for _ in range(10))
    frames = demo_bag_frames().images
    steps = [float(np.mean(np.abs(thumbnail(after) - thumbnail(before))))
             for before, after in zip(frames, frames[1:])]
    assert noise < 0.2 < DEFAULT_REUSE_THRESHOLD < 0.5 < min(steps)


def test_a_static_camera_with_sensor_noise_reuses_and_publishes_what_it_would_have(
        embedder: ClipEmbedder, bank: RecognizerBank):
    rng = np.random.default_rng(1)
    frames = []
    for family, state in (("light", True), ("room_door", False)):
        scene = render_frame(family, state, seed=11)
        frames += [noisy(scene, 4.0, rng) for _ in range(20)]
    with_reuse, reused = published(embedder, bank, frames, ReuseConfig(max_age_s=0.0))
    without, none_reused = published(embedder, bank, frames, OFF)
    assert with_reuse == without
    assert (reused, none_reused) == (38, 0), "all but the first frame of each scene"


def test_the_demo_patrol_never_reuses_so_its_states_are_unchanged(
        embedder: ClipEmbedder, bank: RecognizerBank):
    frames = list(demo_bag_frames().images)
    with_reuse, reused = published(embedder, bank, frames, ReuseConfig())
    without, _ = published(embedder, bank, frames, OFF)
    assert reused == 0 and with_reuse == without


def test_an_embedding_is_reused_only_while_young_and_only_for_a_small_change():
    reuse = FrameReuse(ReuseConfig(threshold=0.4, max_age_s=2.0))
    frame = render_frame("display", True, seed=3)
    embedding = np.ones(4, dtype=np.float32)
    found, small = reuse.lookup(frame, now_s=10.0)
    assert found is None, "nothing embedded yet"
    reuse.remember(small, embedding, now_s=10.0)
    assert reuse.lookup(frame, now_s=11.9)[0] is embedding
    assert reuse.lookup(frame, now_s=12.0)[0] is None, "older than max_age_s"
    moved = frame.copy()
    moved[:48] = 0  # a tenth of the view goes dark
    assert reuse.lookup(moved, now_s=10.5)[0] is None
    off = FrameReuse(ReuseConfig(threshold=0.0))
    assert off.lookup(frame, now_s=0.0) == (None, None)


@pytest.mark.parametrize(("threshold", "max_age_s", "named"), [
    (-1.0, 2.0, "reuse threshold -1.0"), (float("nan"), 2.0, "reuse threshold nan"),
    (0.4, -2.0, "reuse max age -2.0 s")])
def test_bad_settings_are_refused_naming_the_setting(threshold: float, max_age_s: float,
                                                     named: str):
    with pytest.raises(ClipStateError, match=named):
        ReuseConfig(threshold=threshold, max_age_s=max_age_s)


def area_thumbnail(image: np.ndarray) -> np.ndarray:
    """The thumbnail as ``cv2.resize`` makes it on the float32 grey frame (the reference)."""
    grey = cv2.cvtColor(np.ascontiguousarray(image), cv2.COLOR_RGB2GRAY).astype(np.float32)
    return cv2.resize(grey, THUMBNAIL_SIZE, interpolation=cv2.INTER_AREA)


@settings(max_examples=40, deadline=None)
@given(across=st.integers(1, 8), down=st.integers(1, 8), pad=st.integers(0, 5),
       seed=st.integers(0, 2**32 - 1))
def test_the_thumbnail_is_the_area_average_of_the_grey_frame_at_any_size(
        across: int, down: int, pad: int, seed: int):
    columns, rows = THUMBNAIL_SIZE  # whole blocks (pad 0) or not: the same thumbnail
    rng = np.random.default_rng(seed)
    frame = rng.integers(0, 256, (rows * down + pad, columns * across + pad, 3), dtype=np.uint8)
    small = thumbnail(frame)
    assert small.shape == (rows, columns) and small.dtype == np.float32
    np.testing.assert_allclose(small, area_thumbnail(frame), rtol=0, atol=1e-4)


@pytest.mark.parametrize(("height", "width"), [(480, 640), (720, 1280), (1080, 1920)])
def test_camera_sized_frames_get_the_area_average_thumbnail(height: int, width: int):
    frame = render_frame("room_door", True, seed=3, width=width, height=height)
    np.testing.assert_allclose(thumbnail(frame), area_thumbnail(frame), rtol=0, atol=1e-4)


def test_every_state_change_of_the_fixture_moves_the_thumbnail_past_the_threshold():
    """The basis of the defaults: a state change is never reused, at any difficulty, so the
    maximum age only guards against changes smaller than any measured here (the smallest:
    running water at the hardest difficulty, 0.61 grey levels)."""
    smallest = {}
    for family in FAMILIES:
        steps = [float(np.mean(np.abs(
                     thumbnail(render_scene(family, True, seed=seed, difficulty=difficulty,
                                            size=480))
                     - thumbnail(render_scene(family, False, seed=seed, difficulty=difficulty,
                                              size=480)))))
                 for seed in range(20) for difficulty in (0.0, 1.0)]
        smallest[family] = min(steps)
    assert min(smallest.values()) > DEFAULT_REUSE_THRESHOLD, smallest
