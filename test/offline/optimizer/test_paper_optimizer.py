"""The paper-mode GA (METHOD.md section 6) and the method registry (section 7)."""

from __future__ import annotations

import random

import numpy as np
import pytest

from clip_state_recognition.core import method
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.optimizer import methods
from clip_state_recognition.offline.optimizer.methods import Fit, fit_method, register_method
from clip_state_recognition.offline.optimizer.paper import GAConfig, build_toolbox, optimize_paper

SMALL = GAConfig(population=40, generations=15)
POLARITY = np.array([1, 1, 1, -1, 1, 1])


def needs_weighting(seed: int, n_images: int = 40) -> tuple[np.ndarray, np.ndarray]:
    """A task ALL gets wrong: prompt 0's wording says "true" but it responds to the false
    state, and prompts 4 and 5 (polarity +1) respond to visibility, not to the state."""
    rng = np.random.default_rng(seed)
    labels = np.where(np.arange(n_images) < n_images // 2, 1, -1)
    visibility = rng.normal(0.0, 0.03, n_images)
    sims = 0.25 + rng.normal(0.0, 0.003, (n_images, 6))
    sims[:, 0] -= 0.02 * labels
    sims[:, 1] += 0.01 * labels
    sims[:, 2] += 0.01 * labels
    sims[:, 3] -= 0.01 * labels
    sims[:, 4] += visibility
    sims[:, 5] += visibility
    return sims, labels


def eval_accuracy(fit: Fit, sims: np.ndarray, labels: np.ndarray) -> float:
    return method.accuracy(method.scores(sims, fit.weights), labels, fit.threshold)


def test_same_seed_same_weights_other_seed_other_weights() -> None:
    sims, labels = needs_weighting(0)
    first = optimize_paper(sims, labels, config=SMALL, seed=7)
    second = optimize_paper(sims, labels, config=SMALL, seed=7)
    other = optimize_paper(sims, labels, config=SMALL, seed=8)
    np.testing.assert_array_equal(first.weights, second.weights)
    assert first.threshold == second.threshold
    assert not np.array_equal(first.weights, other.weights)


def test_caller_random_stream_is_left_untouched() -> None:
    sims, labels = needs_weighting(0)
    random.seed(123)
    expected = random.random()
    random.seed(123)
    optimize_paper(sims, labels, config=SMALL, seed=1)
    assert random.random() == expected


def test_weights_stay_within_minus_one_and_one() -> None:
    sims, labels = needs_weighting(0)
    wild = GAConfig(population=30, generations=10, cxpb=1.0, blend_alpha=3.0, mutpb=1.0,
                    mutation_sigma=5.0, mutation_indpb=1.0)
    result = optimize_paper(sims, labels, config=wild, seed=0)
    assert np.all(np.abs(result.weights) <= 1.0)


def test_crossover_and_mutation_clip_to_the_weight_range() -> None:
    wild = GAConfig(blend_alpha=3.0, mutation_sigma=5.0, mutation_indpb=1.0)
    toolbox = build_toolbox(wild, n_prompts=50, evaluate=lambda individual: (0.0,))
    random.seed(0)
    first, second = toolbox.individual(), toolbox.individual()
    children = toolbox.mate(first, second) + toolbox.mutate(toolbox.individual())
    values = np.concatenate([np.asarray(child) for child in children])
    assert np.all(np.abs(values) <= 1.0)
    assert np.count_nonzero(np.abs(values) == 1.0) > 10  # the operators overshot


def test_threshold_is_recomputed_on_the_optimisation_set() -> None:
    sims, labels = needs_weighting(0)
    result = optimize_paper(sims, labels, config=SMALL, seed=0)
    scores = method.scores(sims, result.weights)
    assert result.threshold == method.calc_threshold(scores, labels)
    assert result.fitness == pytest.approx(method.fitness(sims, labels, result.weights, "E2"))


@pytest.mark.parametrize("name", ["OPT-1", "OPT-2", "OPT-3"])
def test_optimised_weights_beat_all_on_a_task_that_needs_weighting(name: str) -> None:
    sims, labels = needs_weighting(0)
    eval_sims, eval_labels = needs_weighting(1)
    baseline = fit_method("ALL", sims, labels, POLARITY)
    optimised = fit_method(name, sims, labels, POLARITY, seed=0,
                           ga_config=GAConfig(population=60, generations=30))
    assert eval_accuracy(baseline, eval_sims, eval_labels) < 0.75
    assert eval_accuracy(optimised, sims, labels) == 1.0
    assert eval_accuracy(optimised, eval_sims, eval_labels) >= 0.85
    assert optimised.fitness_kind == f"E{name[-1]}"


def test_opt2_learns_that_a_prompt_is_worded_the_wrong_way() -> None:
    sims, labels = needs_weighting(0)
    fit = fit_method("OPT-2", sims, labels, POLARITY, seed=0,
                     ga_config=GAConfig(population=60, generations=30))
    assert fit.weights[0] < -0.5  # polarity +1, but it responds to the false state


def test_paper_settings_run_300_generations_of_300() -> None:
    sims, labels = needs_weighting(0, n_images=20)
    fit = fit_method("OPT-2", sims, labels, POLARITY, seed=0)
    assert fit.details["generations"] == 300
    assert fit.details["population"] == 300
    # eaSimple re-evaluates the ~60% of offspring that were mated (0.5) or mutated (0.2)
    assert 300 + 0.5 * 300 * 300 < fit.details["evaluations"] < 300 + 0.7 * 300 * 300
    assert eval_accuracy(fit, sims, labels) == 1.0


def test_progress_bar_goes_to_stderr(capsys: pytest.CaptureFixture[str]) -> None:
    sims, labels = needs_weighting(0)
    optimize_paper(sims, labels, config=GAConfig(population=10, generations=3), seed=0,
                   progress=True)
    captured = capsys.readouterr()
    assert "GA generations" in captured.err
    assert captured.out == ""


def test_method_fitness_kind_wins_over_the_config() -> None:
    sims, labels = needs_weighting(0)
    fit = fit_method("OPT-1", sims, labels, POLARITY,
                     ga_config=GAConfig(population=10, generations=2, fitness="E3"))
    assert fit.fitness_kind == "E1"
    assert fit.details["fitness"] == method.fitness(sims, labels, fit.weights, "E1")


def test_baselines_match_the_method_module() -> None:
    sims, labels = needs_weighting(0)
    for name, function in (("ALL", method.fit_all), ("ONE", method.fit_one)):
        fit = fit_method(name, sims, labels, POLARITY)
        weights, threshold = function(sims, labels, POLARITY)
        np.testing.assert_array_equal(fit.weights, weights)
        assert fit.threshold == threshold
        assert fit.method == name and fit.seed is None and fit.fitness_kind is None


def test_unknown_method_lists_the_valid_ones() -> None:
    sims, labels = needs_weighting(0)
    with pytest.raises(OptimizationError, match="OPT-1, OPT-2, OPT-3, ALL, ONE"):
        fit_method("OPT-9", sims, labels, POLARITY)


@pytest.mark.parametrize(("labels", "polarity", "message"), [
    (np.ones(40, dtype=int), POLARITY, "both states"),
    (np.r_[np.ones(20), np.zeros(20)], POLARITY, r"\+1"),
    (np.r_[np.ones(20), -np.ones(19)], POLARITY, "labels"),
    (None, np.array([1, 1, 1]), "polarity"),
])
def test_malformed_problems_are_rejected(labels: np.ndarray | None, polarity: np.ndarray,
                                         message: str) -> None:
    sims, good_labels = needs_weighting(0)
    with pytest.raises(OptimizationError, match=message):
        fit_method("OPT-2", sims, good_labels if labels is None else labels, polarity)


def test_bad_ga_settings_are_rejected() -> None:
    with pytest.raises(OptimizationError, match="population"):
        GAConfig(population=1)
    with pytest.raises(OptimizationError, match="cxpb"):
        GAConfig(cxpb=1.5)
    with pytest.raises(OptimizationError, match="fitness"):
        GAConfig(fitness="E4")  # type: ignore[arg-type]


def test_a_registered_method_is_usable_by_name(monkeypatch: pytest.MonkeyPatch) -> None:
    monkeypatch.setattr(methods, "METHODS", dict(methods.METHODS))

    def first_prompt(request: methods.FitRequest) -> Fit:
        weights = np.zeros(request.a_opt.shape[1])
        weights[1] = 1.0
        threshold = method.calc_threshold(method.scores(request.a_opt, weights), request.y_opt)
        return Fit("", weights, threshold, None, None, 0.0)

    register_method("FIRST", first_prompt, "prompt 1 alone")
    sims, labels = needs_weighting(0)
    fit = fit_method("FIRST", sims, labels, POLARITY)
    assert fit.method == "FIRST" and fit.weights[1] == 1.0
    with pytest.raises(OptimizationError, match="already registered"):
        register_method("FIRST", first_prompt, "again")
