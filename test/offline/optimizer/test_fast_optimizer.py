"""The vectorised fitness equals the reference; fast mode is at least as fit as paper mode."""

from __future__ import annotations

import numpy as np
import population_support as vectorised
import pytest

from clip_state_recognition.core import method
from clip_state_recognition.fixture import synthetic
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.optimizer import fast
from clip_state_recognition.offline.optimizer.paper import GAConfig, optimize_paper


def random_scores(rng: np.random.Generator, rows: int, count: int, *, ties: bool) -> np.ndarray:
    """Scores; with ``ties`` quantised to a few levels so that many are equal."""
    values = rng.normal(0.25, 0.02, size=(rows, count))
    return np.round(values / 0.01) * 0.01 if ties else values


LABEL_CASES = {
    "balanced": lambda rng, count: rng.permutation(np.where(np.arange(count) % 2 == 0, 1, -1)),
    "random": lambda rng, count: rng.choice((1, -1), size=count),
    "all true": lambda rng, count: np.ones(count, dtype=int),
    "all false": lambda rng, count: -np.ones(count, dtype=int),
}


@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize("labels_case", sorted(LABEL_CASES))
@pytest.mark.parametrize("count", [1, 2, 5, 20, 80])
def test_population_thresholds_equal_algorithm_1_bit_for_bit(ties, labels_case, count):
    rng = np.random.default_rng(count)
    labels = LABEL_CASES[labels_case](rng, count)
    e = random_scores(rng, 40, count, ties=ties)
    expected = np.array([method.calc_threshold(row, labels) for row in e])
    np.testing.assert_array_equal(vectorised.population_thresholds(e, labels), expected)


def test_population_thresholds_handle_constant_and_fully_tied_rows():
    labels = np.array([1, -1, 1, -1, -1])
    e = np.array([[0.3] * 5, [0.1, 0.1, 0.2, 0.2, 0.2], [0.5, 0.4, 0.3, 0.2, 0.1]])
    expected = [method.calc_threshold(row, labels) for row in e]
    np.testing.assert_array_equal(vectorised.population_thresholds(e, labels), expected)


@pytest.mark.parametrize("kind", method.FITNESS_KINDS)
@pytest.mark.parametrize("ties", [False, True])
@pytest.mark.parametrize("labels_case", sorted(LABEL_CASES))
def test_fitness_from_scores_equals_reference(kind, ties, labels_case):
    rng = np.random.default_rng(7)
    labels = LABEL_CASES[labels_case](rng, 20)
    e = random_scores(rng, 30, 20, ties=ties)
    expected = np.array([method.fitness_from_scores(row, labels, kind) for row in e])
    got = vectorised.population_fitness_from_scores(e, labels, kind)
    if kind == "E1":
        np.testing.assert_array_equal(got, expected)
    else:
        np.testing.assert_allclose(got, expected, rtol=1e-12, atol=1e-12)


@pytest.mark.parametrize("kind", method.FITNESS_KINDS)
def test_population_fitness_equals_reference_and_zero_weights_are_worst(kind):
    rng = np.random.default_rng(3)
    task = synthetic.make_task("mixed", 2, n_prompts=16)
    population = rng.uniform(-1.0, 1.0, size=(50, 16))
    population[4] = 0.0
    expected = np.array([method.fitness(task.a_opt, task.y_opt, w, kind) for w in population])
    got = vectorised.population_fitness(task.a_opt, task.y_opt, population, kind)
    assert got[4] == method.WORST_FITNESS == expected[4]
    finite = np.isfinite(expected)
    np.testing.assert_allclose(got[finite], expected[finite], rtol=1e-10)


def test_population_scores_equal_reference_scores():
    rng = np.random.default_rng(0)
    a = rng.normal(size=(12, 6))
    population = rng.uniform(-1.0, 1.0, size=(9, 6))
    expected = np.array([method.scores(a, w) for w in population])
    np.testing.assert_allclose(vectorised.population_scores(a, population), expected, rtol=1e-12)


def test_mismatched_shapes_are_refused_with_an_optimization_error():
    with pytest.raises(OptimizationError, match="do not match"):
        vectorised.population_scores(np.zeros((4, 3)), np.zeros((2, 5)))
    with pytest.raises(OptimizationError, match="do not match"):
        vectorised.population_thresholds(np.zeros((2, 4)), [1, -1, 1])


@pytest.mark.parametrize("kind", method.FITNESS_KINDS)
@pytest.mark.parametrize("seed", [0, 1])
def test_fast_mode_is_at_least_as_fit_as_paper_mode_on_the_same_data(kind, seed):
    task = synthetic.make_task("mixed", 5 + seed, n_prompts=8, n_opt=20)
    small = {"population": 60, "generations": 40}
    paper = optimize_paper(task.a_opt, task.y_opt, config=GAConfig(fitness=kind, **small),
                           seed=seed)
    quick = fast.optimize_fast(task.a_opt, task.y_opt, kind=kind, seed=seed,
                               config=fast.FastConfig(**small))
    paper_fitness = method.fitness(task.a_opt, task.y_opt, paper.weights, kind)
    assert quick.fitness >= paper_fitness
    assert quick.fitness == method.fitness(task.a_opt, task.y_opt, quick.weights, kind)


def test_fast_mode_result_is_a_valid_reproducible_recognizer():
    task = synthetic.make_task("offset", 3, n_prompts=16)
    config = fast.FastConfig(population=40, generations=20, polish_iterations=10)
    first = fast.optimize_fast(task.a_opt, task.y_opt, kind="E2", seed=11, config=config)
    again = fast.optimize_fast(task.a_opt, task.y_opt, kind="E2", seed=11, config=config)
    np.testing.assert_array_equal(first.weights, again.weights)
    assert np.all(np.abs(first.weights) <= 1.0) and np.any(first.weights)
    assert first.threshold == method.calc_threshold(
        method.scores(task.a_opt, first.weights), task.y_opt)
    assert len(first.best_per_generation) >= config.generations
    assert list(first.best_per_generation) == sorted(first.best_per_generation)


def test_replica_runs_the_plain_ga_with_a_hall_of_fame():
    task = synthetic.make_task("noisy", 0, n_prompts=8)
    config = fast.FastConfig.replica(population=30, generations=15)
    result = fast.optimize_fast(task.a_opt, task.y_opt, kind="E2", seed=0, config=config)
    assert result.evaluations == 30 * 16
    assert len(result.best_per_generation) == 15
    assert result.fitness == pytest.approx(max(result.best_per_generation), rel=1e-12)


def test_one_class_data_is_refused_with_a_clear_error():
    with pytest.raises(OptimizationError, match="one state only"):
        fast.optimize_fast(np.zeros((4, 3)), [1, 1, 1, 1])


@pytest.mark.parametrize("images, prompts", [(20, 16), (80, 8), (80, 16)])
def test_knife_edge_optima_keep_their_fitness_under_the_reference(images, prompts):
    task = synthetic.make_task("mixed", 1, n_prompts=prompts, n_opt=images)
    result = fast.optimize_fast(task.a_opt, task.y_opt, kind="E2", seed=0)
    assert method.fitness(task.a_opt, task.y_opt, result.weights, "E2") == result.fitness
    assert result.fitness >= max(result.best_per_generation) - 1e-6
    assert method.fitness(task.a_opt, task.y_opt, result.weights, "E1") == images
