"""Methods aimed at unseen images: valid recognizers that beat the paper's GA where it
over-fits."""

from __future__ import annotations

import numpy as np
import pytest

from clip_state_recognition.core import method
from clip_state_recognition.fixture import synthetic
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.optimizer import generalize
from clip_state_recognition.offline.optimizer.fast import FastConfig
from clip_state_recognition.offline.optimizer.methods import METHODS, fit_method



def r_eval(task, fitted) -> float:
    return method.accuracy(method.scores(task.a_eval, fitted.weights), task.y_eval,
                           fitted.threshold)


@pytest.mark.parametrize("name", ["FISHER", "FISHER-P", "LINEAR", "CV", "ALL", "ONE"])
def test_every_method_gives_weights_in_range_and_the_algorithm_1_threshold(name):
    task = synthetic.make_task("mixed", 1)
    fitted = generalize.candidate_fit(name)(task.a_opt, task.y_opt, task.polarity, seed=0)
    assert fitted.weights.shape == (task.n_prompts,)
    assert np.all(np.abs(fitted.weights) <= 1.0) and np.any(fitted.weights)
    assert fitted.threshold == method.calc_threshold(
        method.scores(task.a_opt, fitted.weights), task.y_opt)


def test_centred_fisher_weights_sum_to_zero_so_a_common_offset_moves_no_decision():
    task = synthetic.make_task("offset", 0)
    fitted = generalize.fit_fisher(task.a_opt, task.y_opt, task.polarity)
    assert abs(fitted.weights.sum()) < 1e-9
    shifted = task.a_eval + 0.05
    np.testing.assert_allclose(method.scores(shifted, fitted.weights),
                               method.scores(task.a_eval, fitted.weights), atol=1e-12)


def test_ledoit_wolf_shrinkage_is_small_with_many_samples_and_large_with_few():
    rng = np.random.default_rng(0)
    mixing = rng.normal(size=(6, 6))
    many = rng.normal(size=(4000, 6)) @ mixing
    few = rng.normal(size=(4, 6)) @ mixing
    assert generalize.ledoit_wolf_shrinkage(many - many.mean(axis=0)) < 0.05
    assert generalize.ledoit_wolf_shrinkage(few - few.mean(axis=0)) > 0.3


def test_polarity_prior_trusts_wording_when_data_are_noise_and_data_when_they_are_clear():
    pattern = np.array([1.0, -1.0, 1.0, -1.0])
    noise = np.eye(4) * 0.01
    noisy, _, spread = generalize.polarity_prior_difference(
        np.array([0.12, -0.05, 0.08, -0.11]), noise, pattern)
    assert spread == 0.0
    np.testing.assert_allclose(noisy / noisy[0], pattern)
    clear = np.array([3.0, 2.0, -1.0, -4.0])
    posterior, _, spread = generalize.polarity_prior_difference(clear, noise, pattern)
    assert spread > 1.0
    np.testing.assert_allclose(posterior, clear, atol=0.05)


@pytest.mark.parametrize("family", ["offset", "contradicting", "shift"])
def test_fisher_prior_beats_the_paper_ga_on_unseen_images_where_it_over_fits(family):
    gains = []
    for seed in range(4):
        task = synthetic.make_task(family, seed)
        ga = generalize.fit_fast(task.a_opt, task.y_opt, task.polarity, seed=seed, kind="E2",
                                 config=FastConfig.replica(population=60, generations=60))
        fisher = generalize.fit_fisher_prior(task.a_opt, task.y_opt, task.polarity)
        gains.append(r_eval(task, fisher) - r_eval(task, ga))
    assert np.mean(gains) > 0.03


def test_cross_validated_accuracy_holds_every_image_out_once_per_repeat():
    task = synthetic.make_task("mixed", 2)
    calls = []

    def fit(train_a, train_y, seed):
        calls.append(train_y.size)
        return method.fit_all(train_a, train_y, task.polarity)

    accuracy, correct = generalize.cross_validated_accuracy(fit, task.a_opt, task.y_opt,
                                                            folds=5, repeats=2)
    assert correct.shape == (2, 20)
    assert calls == [16] * 10
    assert accuracy == pytest.approx(correct.mean())


def test_folds_shrink_to_the_smaller_state_and_one_image_states_are_refused():
    labels = np.array([1, 1, 1, -1, -1, -1, -1, -1, -1, -1])
    assert generalize.usable_folds(labels, 5) == 3
    with pytest.raises(OptimizationError, match="at least 2 images"):
        generalize.usable_folds(np.array([1, -1, -1, -1]), 5)


def test_cv_select_records_its_choice_and_refuses_itself_as_a_candidate():
    task = synthetic.make_task("contradicting", 1)
    fitted = generalize.fit_cv_select(task.a_opt, task.y_opt, task.polarity, seed=0)
    assert fitted.details["chosen"] in generalize.CV_CANDIDATES
    assert set(fitted.details["cv_accuracy"]) == set(generalize.CV_CANDIDATES)
    with pytest.raises(OptimizationError, match="CV itself"):
        generalize.fit_cv_select(task.a_opt, task.y_opt, task.polarity, candidates=("CV",))


def test_new_methods_are_registered_and_record_their_name():
    task = synthetic.make_task("visibility", 0)
    for name in ("FISHER", "FISHER-P", "CV"):
        assert name in METHODS
        fit = fit_method(name, task.a_opt, task.y_opt, task.polarity, seed=0)
        assert fit.method == name


@pytest.mark.parametrize("name", ["LINEAR", "BAG-2"])
def test_dropped_methods_are_refused_with_the_valid_names(name):
    task = synthetic.make_task("visibility", 0)
    with pytest.raises(OptimizationError, match="unknown method .*CV"):
        fit_method(name, task.a_opt, task.y_opt, task.polarity, seed=0)


def test_fast_methods_honour_the_ga_size_options():
    from clip_state_recognition.offline.optimizer.paper import GAConfig

    task = synthetic.make_task("mixed", 0, n_prompts=8)
    fit = fit_method("FAST-2", task.a_opt, task.y_opt, task.polarity, seed=0,
                     ga_config=GAConfig(population=20, generations=5))
    assert fit.fitness_kind == "E2"
    assert fit.details["fitness"] == method.fitness(task.a_opt, task.y_opt, fit.weights, "E2")


def test_bad_problems_are_refused_with_optimization_errors():
    with pytest.raises(OptimizationError, match="both states"):
        generalize.fit_fisher(np.zeros((4, 3)), [1, 1, 1, 1], [1, -1, 1])
    with pytest.raises(OptimizationError, match="one value per prompt"):
        generalize.fit_fisher_prior(np.zeros((4, 3)), [1, -1, 1, -1], [1, -1])
    with pytest.raises(OptimizationError, match="unknown candidate"):
        generalize.candidate_fit("SVM")


def test_benchmark_criterion_and_default_rule_follow_the_measured_gains():
    from clip_state_recognition.bench import generalization_stats as bench
    from clip_state_recognition.bench.generalization_report import worst_case_lines

    records = []
    gains = {"A": (6.0, 5.0, 4.0), "B": (9.0, 9.0, -8.0), "C": (6.5, 4.5, 3.5)}
    for family_index, family in enumerate(("f1", "f2", "f3")):
        for seed in range(4):
            base = 0.70 + 0.01 * seed
            records.append(bench.Record(family, seed, "OPT-2", 1.0, base, 0.0))
            for name, by_family in gains.items():
                records.append(bench.Record(family, seed, name, 1.0,
                                            base + by_family[family_index] / 100, 0.0))
    families, table = bench.summarise(records, ["OPT-2", *gains])
    assert table["f1", "A"].gain == pytest.approx(6.0)
    assert bench.verdict(families, table, "A")[3] is True
    assert bench.verdict(families, table, "B")[1:3] == (pytest.approx(-8.0), "f3")
    assert bench.verdict(families, table, "B")[3] is False
    spread = bench.spreads(records, ["OPT-2", *gains])
    assert spread["B"].worst == pytest.approx(71.5 - 8.0) and spread["B"].worst_family == "f3"
    assert spread["B"].mean == pytest.approx(71.5 + 10.0 / 3)
    assert spread["A"].p10 == pytest.approx(np.percentile(
        [70 + seed + gain for gain in gains["A"] for seed in range(4)], 10))
    # B has the best mean but its worst family is 12 points below A's: not eligible.
    assert bench.choose_default(spread, ["A", "B", "C"]) == "A"
    # A misses the goal on a patrol state: the next best eligible mean (C) is the default.
    patrol = {"A": {"light_on": {"accuracy": 0.85, "filtered_accuracy": 0.8}},
              "C": {"light_on": {"accuracy": 0.95, "filtered_accuracy": 0.9}}}
    assert bench.choose_default(spread, ["A", "B", "C"], patrol=patrol) == "C"
    lines = worst_case_lines(spread, ["OPT-2", *gains], "C", patrol)
    assert any(line.startswith("| **C** (default) |") for line in lines)
    assert any("The rule picks **C**" in line for line in lines)
