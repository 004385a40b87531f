"""The demo loop offline: recognizers fitted on lap 1 of the patrol bag are right on lap 2."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.fixture import patrol, patrol_fit
from clip_state_recognition.offline.optimizer.methods import DEFAULT_METHOD


@pytest.fixture(scope="module")
def lap_tasks() -> list[patrol_fit.LapTask]:
    torch.set_num_threads(1)
    embedder = ClipEmbedder(ModelSpec.fixture(), device="cpu")
    return patrol_fit.load_lap_tasks(embedder)


def test_fit_frames_come_from_lap_1_only_and_cover_both_states(lap_tasks):
    truth = patrol.patrol_ground_truth()
    assert [task.name for task in lap_tasks] == [scene.state for scene in patrol.SCENES]
    for task in lap_tasks:
        assert {truth.lap_at(int(stamp)) for stamp in task.fit_stamps_ns} == {0}
        assert set(task.y_fit.tolist()) == {1, -1}
        assert np.sum(task.y_fit == 1) <= patrol_fit.MAX_PER_CLASS
        assert np.sum(task.y_check != 0) == 24  # one 6 s stop at 4 Hz on lap 2


def test_the_default_method_fitted_on_lap_1_reaches_the_goal_on_every_state_of_lap_2(
        lap_tasks):
    scores = patrol_fit.lap_scores(lap_tasks, {DEFAULT_METHOD: patrol_fit.registry_fit(
        DEFAULT_METHOD)})[DEFAULT_METHOD]
    for name, score in scores.items():
        assert score.accuracy >= patrol_fit.GOAL, f"{name}: {score.accuracy:.3f} on lap 2"
        # The filter delays each change by consecutive_frames - 1 frames: it never helps
        # on frames this clean, but it must not cost more than two changes' worth.
        assert score.filtered_accuracy >= score.accuracy - 2 * 2 / score.frames, name
