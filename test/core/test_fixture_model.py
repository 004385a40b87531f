"""The shipped fixture CLIP: it loads like real weights and really recognises rendered states."""

from __future__ import annotations

import json

import numpy as np
import pytest
import torch

from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.fixture import FAMILIES, render_frame, render_scene
from clip_state_recognition.fixture.captions import zero_shot_prompts
from clip_state_recognition.core.model_spec import FIXTURE_DIR, ModelSpec, file_sha256

PER_STATE = 8
TEST_SEED_BASE = 7_000_000
"""Scene seeds of this test; training uses 1_000_000+, the datasets 2_000_000+."""
MIN_FAMILY_ACCURACY = 0.625
"""Two-prompt accuracy every family must reach on 16 fresh in-domain renders (10 of 16; the
shipped checkpoint's weakest families, handbag and water, score about 0.7-0.75 here)."""
MIN_MEAN_ACCURACY = 0.85
"""Mean over the eleven families (the shipped checkpoint: about 0.92)."""


@pytest.fixture(scope="module")
def embedder() -> ClipEmbedder:
    torch.set_num_threads(1)
    return ClipEmbedder(ModelSpec.fixture(), device="cpu")


def _two_prompt_accuracy(embedder: ClipEmbedder, family: str, images: list[np.ndarray],
                         states: list[bool]) -> float:
    prompts = embedder.embed_texts(list(zero_shot_prompts(family)))
    similarities = embedder.embed_images(images) @ prompts.T
    predicted = similarities[:, 0] >= similarities[:, 1]
    return float(np.mean(predicted == np.asarray(states)))


def test_the_fixture_is_a_small_local_dir_model_with_a_card() -> None:
    config = json.loads((FIXTURE_DIR / "open_clip_config.json").read_text())
    assert {"model_cfg", "preprocess_cfg"} <= set(config)
    weights = FIXTURE_DIR / "open_clip_model.safetensors"
    assert weights.stat().st_size <= 20 * 1024 * 1024
    card = (FIXTURE_DIR / "MODEL_CARD.md").read_text()
    assert "not a real clip" in card.replace("**", "").lower()


def test_loads_through_model_spec_fixture(embedder: ClipEmbedder) -> None:
    reference = embedder.model_ref
    assert reference.checkpoint_sha256 == file_sha256(
        (FIXTURE_DIR / "open_clip_model.safetensors").resolve())
    embeddings = embedder.embed_texts(["an open door", "a closed door"])
    assert embeddings.shape == (2, 64)
    assert np.allclose(np.linalg.norm(embeddings, axis=1), 1.0, atol=1e-4)


def test_zero_shot_two_prompt_accuracy_on_fresh_renders(embedder: ClipEmbedder) -> None:
    accuracies = {}
    for family in FAMILIES:
        states = [True] * PER_STATE + [False] * PER_STATE
        images = [render_scene(family, state, seed=TEST_SEED_BASE + 2 * k + int(state),
                               difficulty=0.3)
                  for state, k in zip(states, list(range(PER_STATE)) * 2)]
        accuracies[family] = _two_prompt_accuracy(embedder, family, images, states)
    weak = {family: value for family, value in accuracies.items()
            if value < MIN_FAMILY_ACCURACY}
    assert not weak, f"two-prompt accuracy below {MIN_FAMILY_ACCURACY}: {weak}"
    assert np.mean(list(accuracies.values())) >= MIN_MEAN_ACCURACY, accuracies


def test_camera_frames_are_recognised_after_preprocessing(embedder: ClipEmbedder) -> None:
    states = [True, False] * 4
    frames = [render_frame("room_door", state, seed=TEST_SEED_BASE + 100 + k)
              for k, state in enumerate(states)]
    assert frames[0].shape == (480, 640, 3)
    assert _two_prompt_accuracy(embedder, "room_door", frames, states) >= 0.75


def test_a_fitted_recognizer_round_trips_and_decides_its_own_set(embedder: ClipEmbedder,
                                                                 tmp_path) -> None:
    from clip_state_recognition.fixture.captions import training_words
    from clip_state_recognition.fixture.datasets import render_split, task_by_name
    from clip_state_recognition.fixture.results import measure_task
    from clip_state_recognition.offline.optimizer.paper import GAConfig
    from clip_state_recognition.core.recognizer_file import load_recognizer, save_recognizer

    task = task_by_name("display")
    row, recognizer = measure_task(task, embedder, seed=0, methods=("OPT-2", "ALL"),
                                   known_words=training_words(scenes_per_state=2,
                                                              captions_per_scene=20),
                                   ga_config=GAConfig(population=40, generations=10))
    assert row["methods"]["ALL"]["r_opt"] >= 0.75
    path = tmp_path / f"{recognizer.name}.yaml"
    save_recognizer(recognizer, path)
    loaded = load_recognizer(path, expected_model=embedder.model_ref)
    assert loaded.provenance.method == "OPT-2" and loaded.provenance.fitted
    # The same provenance as 'clip-state optimize' writes (one builder for both).
    assert loaded.provenance.n_eval == row["n_eval"] and loaded.provenance.margin is not None
    assert loaded.provenance.r_eval == pytest.approx(row["methods"]["OPT-2"]["r_eval"])
    d_opt = render_split(task, "opt")
    similarities = embedder.embed_images(d_opt.images) @ embedder.embed_texts(
        list(loaded.texts)).T
    decided = np.asarray(loaded.decide(similarities))
    assert np.mean(decided == (d_opt.labels == 1)) == pytest.approx(
        row["methods"]["OPT-2"]["r_opt"])


def test_shipped_fixture_recognizers_are_valid_for_this_checkpoint(
        embedder: ClipEmbedder) -> None:
    from clip_state_recognition.fixture.datasets import TASKS
    from clip_state_recognition.fixture.results import RECOGNIZERS
    from clip_state_recognition.core.recognizer_file import load_recognizers

    recognizers, errors = load_recognizers([RECOGNIZERS], expected_model=embedder.model_ref)
    assert not errors, [str(error) for error in errors]
    assert len(recognizers) == len(TASKS)
    assert all(recognizer.provenance.fitted for recognizer in recognizers)
