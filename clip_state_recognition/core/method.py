"""The paper's method, exactly as ``shared/METHOD.md`` defines it (sections 2, 4, 5 and 7): ``a``
is ``T x N`` similarities (T images, N prompts), ``labels`` +1 / -1, ``w`` weights in [-1, 1]."""

from __future__ import annotations

from typing import Literal

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.errors import OptimizationError

FitnessKind = Literal["E1", "E2", "E3"]
FITNESS_KINDS: tuple[str, ...] = ("E1", "E2", "E3")
WORST_FITNESS = float("-inf")
"""Fitness given to an undefined recognizer (all weights zero)."""


def as_labels(labels: ArrayLike) -> NDArray[np.int64]:
    """``labels`` as an int vector of +1/-1, raising if any other value appears."""
    array = np.asarray(labels)
    if array.ndim != 1 or array.size == 0:
        raise OptimizationError(f"labels must be a non-empty vector, got shape {array.shape}")
    if not np.all(np.isin(array, (1, -1))):
        raise OptimizationError("labels must be +1 (state true) or -1 (state false)")
    return array.astype(np.int64)


def check_kind(kind: str) -> None:
    """Raise :class:`OptimizationError` unless ``kind`` is one of :data:`FITNESS_KINDS`."""
    if kind not in FITNESS_KINDS:
        raise OptimizationError(f"unknown fitness '{kind}': use one of {FITNESS_KINDS}")


def check_finite(values: NDArray[np.float64], what: str) -> None:
    """Raise :class:`OptimizationError` naming ``what`` if ``values`` hold NaN or infinity."""
    if not np.all(np.isfinite(values)):
        raise OptimizationError(f"{what} contain NaN or infinity")


def scores(a: ArrayLike, w: ArrayLike) -> NDArray[np.float64]:
    """Weighted-sum scores ``e^t = sum_i w_i a_i^t / sum_i |w_i|`` (METHOD.md section 2)."""
    sims = np.asarray(a, dtype=np.float64)
    weights = np.asarray(w, dtype=np.float64)
    if sims.ndim != 2 or weights.shape != (sims.shape[1],):
        raise OptimizationError(
            f"similarities {sims.shape} and weights {weights.shape} do not match (T x N, N)")
    norm = np.abs(weights).sum()
    if norm == 0.0:
        raise OptimizationError("all weights are zero: the recognizer is undefined")
    return sims @ weights / norm


def _edge_step(sorted_scores: NDArray[np.float64]) -> float:
    """Distance used to place a threshold just outside the range of the scores."""
    if sorted_scores.size > 1:
        spread = float(sorted_scores[0] - sorted_scores[-1])
        step = 0.5 * spread / (sorted_scores.size - 1)
        if step > 0.0:
            return step
    return 1e-6


def calc_threshold(e: ArrayLike, labels: ArrayLike) -> float:
    """Algorithm 1: the threshold ``C_thre`` (true when ``e > C_thre``) maximising correct answers.

    The midpoint after the prefix of descending scores whose label sum is largest (ties: the
    later), with METHOD.md section 4's fixes: above the largest score when no prefix helps, just
    below the smallest when the prefix is all of them.
    """
    label_vector = as_labels(labels)
    score_vector = np.asarray(e, dtype=np.float64)
    if score_vector.shape != label_vector.shape:
        raise OptimizationError(
            f"scores {score_vector.shape} and labels {label_vector.shape} differ in length")
    check_finite(score_vector, "scores")
    order = np.argsort(-score_vector, kind="stable")
    sorted_scores = score_vector[order]
    running = np.cumsum(label_vector[order])
    step = _edge_step(sorted_scores)
    # Prefix length 0 ("predict all false") has b = 0; a prefix ending at k replaces it when
    # its b is >= the best so far, so the last of the tied maxima wins.
    best_index, best_b = -1, 0
    for index, b in enumerate(running):
        if b >= best_b:
            best_b, best_index = int(b), index
    if best_index < 0:
        return float(sorted_scores[0] + step)
    if best_index == sorted_scores.size - 1:
        return float(sorted_scores[-1] - step)
    return float(0.5 * (sorted_scores[best_index] + sorted_scores[best_index + 1]))


def accuracy(e: ArrayLike, labels: ArrayLike, threshold: float) -> float:
    """Fraction of images whose predicted state (``e > threshold``) equals the label."""
    label_vector = as_labels(labels)
    predicted = np.asarray(e, dtype=np.float64) > threshold
    return float(np.mean(predicted == (label_vector == 1)))


def fitness_from_scores(e: ArrayLike, labels: ArrayLike, kind: FitnessKind, *,
                        alpha2: float = 1.0, alpha3: float = 1e-5) -> float:
    """E1/E2/E3 of METHOD.md section 5 for already computed scores ``e``."""
    check_kind(kind)
    label_vector = as_labels(labels)
    score_vector = np.asarray(e, dtype=np.float64)
    margin = score_vector - calc_threshold(score_vector, label_vector)
    positive = label_vector == 1
    e1 = float(np.count_nonzero(label_vector * margin > 0))
    if kind == "E1":
        return e1
    mu = float(margin[positive].sum() - margin[~positive].sum())
    if kind == "E2":
        return e1 + alpha2 * mu
    sigma = _class_spread(score_vector, positive)
    # sigma == 0 (a class with one image, or constant scores): the ratio is undefined and
    # the spread term is left out rather than allowed to dominate E1.
    return e1 if sigma == 0.0 else e1 + alpha3 * mu / sigma


def _class_spread(score_vector: NDArray[np.float64], positive: NDArray[np.bool_]) -> float:
    """Product of the within-class standard deviations (0 if a class is empty)."""
    if not positive.any() or positive.all():
        return 0.0
    return float(np.std(score_vector[positive]) * np.std(score_vector[~positive]))


def fitness(a: ArrayLike, labels: ArrayLike, w: ArrayLike, kind: FitnessKind,
            alpha2: float = 1.0, alpha3: float = 1e-5) -> float:
    """Fitness ``E1``, ``E2`` or ``E3`` (METHOD.md 5) of weights ``w`` on similarity ``a``."""
    weights = np.asarray(w, dtype=np.float64)
    if weights.size and not np.any(weights):
        return WORST_FITNESS
    return fitness_from_scores(scores(a, weights), labels, kind, alpha2=alpha2, alpha3=alpha3)


def fit_all(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike) -> tuple[NDArray, float]:
    """Baseline ALL: every prompt weighted by its polarity; threshold by Algorithm 1."""
    weights = np.asarray(polarity, dtype=np.float64)
    return weights, calc_threshold(scores(a, weights), labels)


def fit_one(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike) -> tuple[NDArray, float]:
    """Baseline ONE: the single prompt (weight = polarity) maximising E2; ties: lower index."""
    polarity_vector = np.asarray(polarity, dtype=np.float64)
    best_index, best_fitness = 0, WORST_FITNESS
    for index, sign in enumerate(polarity_vector):
        weights = np.zeros_like(polarity_vector)
        weights[index] = sign
        value = fitness(a, labels, weights, "E2")
        if value > best_fitness:
            best_index, best_fitness = index, value
    weights = np.zeros_like(polarity_vector)
    weights[best_index] = polarity_vector[best_index]
    return weights, calc_threshold(scores(a, weights), labels)
