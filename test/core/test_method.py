"""The method of METHOD.md sections 4, 5 and 7 against cases worked by hand."""

from __future__ import annotations

import numpy as np
import pytest

from clip_state_recognition.core import method
from clip_state_recognition.errors import OptimizationError

# One prompt column is enough to fix the scores: with w = [1, 0], e = a[:, 0].
SEPARABLE_E = np.array([0.9, 0.8, 0.3, 0.1])
SEPARABLE_Y = np.array([1, 1, -1, -1])


def one_column(e: np.ndarray) -> np.ndarray:
    """Similarities whose first column is ``e`` (the second is ignored by w = [1, 0])."""
    return np.column_stack([e, np.full_like(e, 0.5)])


def test_threshold_is_midpoint_after_best_prefix() -> None:
    # running sums 1, 2, 1, 0: best after the second score -> (0.8 + 0.3) / 2
    assert method.calc_threshold(SEPARABLE_E, SEPARABLE_Y) == pytest.approx(0.55)


def test_threshold_does_not_depend_on_input_order() -> None:
    order = [2, 0, 3, 1]
    assert method.calc_threshold(SEPARABLE_E[order], SEPARABLE_Y[order]) == pytest.approx(0.55)


def test_all_false_best_puts_threshold_above_the_largest_score() -> None:
    e = np.array([0.9, 0.5, 0.1])
    labels = np.array([-1, -1, 1])  # running sums -1, -2, -1: no prefix helps
    threshold = method.calc_threshold(e, labels)
    assert threshold > 0.9
    assert threshold == pytest.approx(0.9 + 0.5 * 0.8 / 2)  # half the mean gap above
    assert method.accuracy(e, labels, threshold) == pytest.approx(2 / 3)  # all said false


def test_best_at_last_element_puts_threshold_below_the_smallest_score() -> None:
    e = np.array([0.9, 0.5, 0.1])
    labels = np.array([1, -1, 1])  # running sums 1, 0, 1: the tie at the end wins
    threshold = method.calc_threshold(e, labels)
    assert threshold < 0.1
    assert method.accuracy(e, labels, threshold) == pytest.approx(2 / 3)  # all said true


def test_ties_take_the_later_position() -> None:
    e = np.array([0.9, 0.7, 0.5, 0.3])
    labels = np.array([1, -1, 1, -1])  # running sums 1, 0, 1, 0: 0.8 and 0.4 tie
    assert method.calc_threshold(e, labels) == pytest.approx(0.4)


def test_a_prefix_tying_with_the_empty_prefix_is_taken() -> None:
    e = np.array([0.9, 0.6, 0.2])
    labels = np.array([-1, 1, -1])  # running sums -1, 0, -1: b = 0 >= b_max = 0 at 0.6
    assert method.calc_threshold(e, labels) == pytest.approx(0.4)


def test_e1_e2_e3_on_a_separable_case() -> None:
    a = one_column(SEPARABLE_E)
    w = [1.0, 0.0]
    # threshold 0.55, d = [0.35, 0.25, -0.25, -0.45]; mu = 0.6 - (-0.7) = 1.3
    assert method.fitness(a, SEPARABLE_Y, w, "E1") == 4.0
    assert method.fitness(a, SEPARABLE_Y, w, "E2") == pytest.approx(5.3)
    # sigma = std(0.9, 0.8) * std(0.3, 0.1) = 0.05 * 0.1
    assert method.fitness(a, SEPARABLE_Y, w, "E3") == pytest.approx(4 + 1e-5 * 1.3 / 0.005)
    assert method.fitness(a, SEPARABLE_Y, w, "E2", alpha2=0.5) == pytest.approx(4.65)


def test_e1_and_e2_with_a_mistake() -> None:
    a = one_column(np.array([0.9, 0.7, 0.5, 0.3]))
    labels = np.array([1, -1, 1, -1])
    # threshold 0.4, d = [0.5, 0.3, 0.1, -0.1]: the 0.7 image is wrong; mu = 0.6 - 0.2
    assert method.fitness(a, labels, [1.0, 0.0], "E1") == 3.0
    assert method.fitness(a, labels, [1.0, 0.0], "E2") == pytest.approx(3.4)


def test_negative_weights_flip_the_scores() -> None:
    a = one_column(SEPARABLE_E)
    # e = -a: every prefix is worse than "all true" ending at the last element, so
    # C_thre = -0.9 - 0.4/3; d = [0.1333, 0.2333, 0.7333, 0.9333]; mu = 0.3667 - 1.6667
    assert method.fitness(a, SEPARABLE_Y, [-1.0, 0.0], "E1") == 2.0
    assert method.fitness(a, SEPARABLE_Y, [-1.0, 0.0], "E2") == pytest.approx(2 - 1.3)


def test_scores_divide_by_the_sum_of_absolute_weights() -> None:
    a = np.array([[0.2, 0.6], [0.4, 0.0]])
    assert method.scores(a, [0.5, -0.5]) == pytest.approx([-0.2, 0.2])
    assert method.fitness(one_column(SEPARABLE_E), SEPARABLE_Y, [0.25, 0.0], "E2") \
        == pytest.approx(5.3)


def test_zero_weights_get_the_worst_fitness() -> None:
    a = one_column(SEPARABLE_E)
    worst = method.fitness(a, SEPARABLE_Y, [0.0, 0.0], "E2")
    assert worst == method.WORST_FITNESS
    assert worst < method.fitness(a, SEPARABLE_Y, [-1.0, 0.0], "E2")
    with pytest.raises(OptimizationError, match="all weights are zero"):
        method.scores(a, [0.0, 0.0])


def test_sigma_guard_keeps_e3_finite() -> None:
    # one image per class: both within-class deviations are 0
    assert method.fitness(one_column(np.array([0.6, 0.2])), np.array([1, -1]), [1.0, 0.0],
                          "E3") == 2.0
    # constant scores within each class
    constant = one_column(np.array([0.5, 0.5, 0.2, 0.2]))
    assert method.fitness(constant, SEPARABLE_Y, [1.0, 0.0], "E3") == 4.0


def test_accuracy_counts_strictly_greater_as_true() -> None:
    assert method.accuracy([0.5, 0.4], [1, -1], 0.4) == 1.0
    assert method.accuracy([0.5, 0.4], [1, 1], 0.5) == 0.0


def test_all_uses_polarity_as_weights() -> None:
    a = np.array([[0.3, 0.1], [0.1, 0.3]])
    weights, threshold = method.fit_all(a, [1, -1], [1, -1])
    assert list(weights) == [1.0, -1.0]
    assert method.accuracy(method.scores(a, weights), [1, -1], threshold) == 1.0


def test_one_picks_the_best_prompt_and_the_lower_index_on_ties() -> None:
    labels = np.array([1, 1, -1, -1])
    useful = np.array([0.3, 0.3, 0.1, 0.1])
    noise = np.array([0.2, 0.1, 0.2, 0.1])
    weights, _ = method.fit_one(np.column_stack([noise, useful, useful]), labels, [1, 1, 1])
    assert list(weights) == [0.0, 1.0, 0.0]
    # the chosen prompt keeps its polarity as weight: reversed, the useful prompt says
    # "all true" (E1 2, mu -0.4: E2 1.6), still better than the noise prompt (E1 1, mu 0)
    weights, _ = method.fit_one(np.column_stack([noise, useful]), labels, [1, -1])
    assert list(weights) == [0.0, -1.0]


def test_bad_labels_are_rejected() -> None:
    with pytest.raises(OptimizationError, match=r"\+1"):
        method.calc_threshold([0.1, 0.2], [1, 0])
    with pytest.raises(OptimizationError, match="differ in length"):
        method.calc_threshold([0.1, 0.2, 0.3], [1, -1])
