"""Synthetic tasks: reproducible, valid similarity sets whose families have their structure."""

from __future__ import annotations

import numpy as np
import pytest

from clip_state_recognition.core import method
from clip_state_recognition.fixture import synthetic
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.similarity_file import load_similarities, save_similarities


def test_same_family_and_seed_give_the_same_task_and_other_seeds_differ():
    first, again = synthetic.make_task("mixed", 3), synthetic.make_task("mixed", 3)
    np.testing.assert_array_equal(first.a_opt, again.a_opt)
    np.testing.assert_array_equal(first.y_eval, again.y_eval)
    assert not np.allclose(first.a_opt, synthetic.make_task("mixed", 7).a_opt)


@pytest.mark.parametrize("name", sorted(synthetic.FAMILIES))
def test_every_family_gives_a_balanced_task_in_the_similarity_file_format(name, tmp_path):
    task = synthetic.make_task(name, 1)
    spec = synthetic.FAMILIES[name]
    assert task.a_opt.shape == (spec.n_opt, synthetic.PROMPT_COUNTS[1])
    assert task.a_eval.shape == (spec.n_eval, synthetic.PROMPT_COUNTS[1])
    assert abs(int(task.y_eval.sum())) <= 1
    assert set(np.unique(task.polarity)) == {-1, 1}
    assert 0.1 < task.a_opt.mean() < 0.4
    path = save_similarities(task, tmp_path / "task.npz")
    np.testing.assert_array_equal(load_similarities(path).a_opt, task.a_opt)


def test_prompt_count_cycles_with_the_seed_and_can_be_set():
    counts = [synthetic.make_task("noisy", seed).n_prompts for seed in range(4)]
    assert counts == list(synthetic.PROMPT_COUNTS)
    assert synthetic.make_task("noisy", 0, n_prompts=5, n_opt=6, n_eval=8).a_eval.shape == (8, 5)


def test_offset_family_is_dominated_by_a_per_image_offset_shared_by_all_prompts():
    task = synthetic.make_task("offset", 0, n_prompts=32, n_eval=400)
    image_means = task.a_eval.mean(axis=1)
    centred = task.a_eval - image_means[:, None]
    assert image_means.std() > 2.0 * centred.std(axis=0).mean()


def test_contradicting_family_has_prompts_whose_response_opposes_their_wording():
    task = synthetic.make_task("contradicting", 2, n_prompts=64, n_eval=2000)
    positive = task.y_eval == 1
    response = task.a_eval[positive].mean(axis=0) - task.a_eval[~positive].mean(axis=0)
    assert 0.2 < np.mean(np.sign(response) != task.polarity) < 0.6


def test_all_prompts_follow_their_wording_works_less_well_where_prompts_contradict_it():
    def all_accuracy(name: str) -> float:
        values = []
        for seed in range(6):
            task = synthetic.make_task(name, seed)
            weights, threshold = method.fit_all(task.a_opt, task.y_opt, task.polarity)
            values.append(method.accuracy(method.scores(task.a_eval, weights), task.y_eval,
                                          threshold))
        return float(np.mean(values))

    assert all_accuracy("contradicting") < all_accuracy("offset") - 0.05


def test_mislabelled_family_flips_only_optimisation_labels():
    task = synthetic.make_task("mislabelled", 0)
    clean = synthetic.make_task(synthetic.with_changes("mislabelled", mislabelled=0), 0)
    np.testing.assert_array_equal(task.a_opt, clean.a_opt)
    assert np.count_nonzero(task.y_opt != clean.y_opt) == 2
    np.testing.assert_array_equal(task.y_eval, clean.y_eval)


def test_unknown_family_and_tiny_sizes_are_refused():
    with pytest.raises(OptimizationError, match="unknown synthetic family"):
        synthetic.make_task("doors", 0)
    with pytest.raises(OptimizationError, match="at least"):
        synthetic.make_task("noisy", 0, n_opt=1)
