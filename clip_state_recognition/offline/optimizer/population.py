"""Vectorised fitness: the scores, thresholds (Algorithm 1) and E1/E2/E3 of a whole
population ``P x N`` of weight vectors in a few array operations (METHOD.md sections 4
and 5). :func:`population_thresholds` equals :func:`method.calc_threshold` bit for bit;
:func:`population_fitness`'s E1 equals :func:`method.fitness` exactly, E2/E3 to within the
rounding of a different summation order (a few units in the last place).
"""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.core.method import (
    WORST_FITNESS,
    FitnessKind,
    as_labels,
    check_finite,
    check_kind,
)

__all__ = [
    "EDGE_STEP_FALLBACK",
    "SAFE_MARGIN",
    "population_fitness",
    "population_fitness_from_scores",
    "population_scores",
    "population_thresholds",
]

EDGE_STEP_FALLBACK = 1e-6
"""Edge step of :func:`method.calc_threshold` when the scores have no spread."""

SAFE_MARGIN = 1e-9
"""Inside the optimiser an image counts as correct only if its margin exceeds this fraction
of the score range, so that E2's knife-edge optima (an image about to cross the threshold)
keep their E1 when the reference recomputes the fitness with other rounding."""


def population_scores(a: ArrayLike, population: ArrayLike) -> NDArray[np.float64]:
    """Scores ``e`` of every individual: ``P x T``, row ``p`` is ``scores(a, population[p])``.

    Rows whose weights are all zero (an undefined recognizer) are returned as zeros; use
    :func:`population_fitness`, which gives them :data:`method.WORST_FITNESS`.

    Args:
        a: ``T x N`` similarities.
        population: ``P x N`` weight vectors.

    Raises:
        OptimizationError: if the shapes do not match.
    """
    sims = np.asarray(a, dtype=np.float64)
    weights = np.asarray(population, dtype=np.float64)
    if sims.ndim != 2 or weights.ndim != 2 or weights.shape[1] != sims.shape[1]:
        raise OptimizationError(
            f"similarities {sims.shape} and population {weights.shape} do not match "
            "(T x N, P x N)")
    return _scores(sims, weights)[0]


def _scores(sims: NDArray[np.float64], weights: NDArray[np.float64]
            ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """:func:`population_scores` on already checked arrays, and which rows are defined
    (weights not all zero)."""
    norms = np.abs(weights).sum(axis=1)
    defined = norms > 0.0
    return (weights @ sims.T) / np.where(defined, norms, 1.0)[:, None], defined


def population_thresholds(e: ArrayLike, labels: ArrayLike) -> NDArray[np.float64]:
    """Algorithm 1 (METHOD.md section 4) for every row of ``e`` at once.

    Equal bit for bit to ``[method.calc_threshold(row, labels) for row in e]``: the same
    stable descending sort, the same running sum of labels, the last of the tied maxima of
    ``b`` (``b >= b_max``, starting from ``b_max = 0`` for "predict all false"), a threshold
    above the largest score when every ``b < 0`` and below the smallest at the last element.

    Args:
        e: ``P x T`` scores (one row per individual).
        labels: Length-T labels, +1 or -1.

    Returns:
        Length-P thresholds.
    """
    return _split(*_checked_scores(e, labels))[0]


def _checked_scores(e: ArrayLike, labels: ArrayLike
                    ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """``P x T`` scores and length-T labels as arrays, checked to match and be finite."""
    label_vector = as_labels(labels)
    score_matrix = np.asarray(e, dtype=np.float64)
    if score_matrix.ndim != 2 or score_matrix.shape[1] != label_vector.size:
        raise OptimizationError(
            f"scores {score_matrix.shape} and labels {label_vector.shape} do not match (P x T)")
    check_finite(score_matrix, "scores")
    return score_matrix, label_vector


def _split(
    score_matrix: NDArray[np.float64], label_vector: NDArray[np.int64],
) -> tuple[NDArray[np.float64], NDArray[np.intp], NDArray[np.intp]]:
    """Algorithm 1 per row: thresholds, the chosen prefix end (-1: none) and the sort order."""
    count = label_vector.size
    order, sorted_scores = _stable_descending_order(score_matrix)
    running = np.cumsum(label_vector[order], axis=1)
    best_b = running.max(axis=1)
    last_of_max = count - 1 - np.argmax((running == best_b[:, None])[:, ::-1], axis=1)
    best_index = np.where(best_b >= 0, last_of_max, -1)
    top, bottom = sorted_scores[:, 0], sorted_scores[:, -1]
    if count > 1:
        step = 0.5 * (top - bottom) / (count - 1)
        step = np.where(step > 0.0, step, EDGE_STEP_FALLBACK)
    else:
        step = np.full(top.shape, EDGE_STEP_FALLBACK)
    rows = np.arange(score_matrix.shape[0])
    inner = np.clip(best_index, 0, count - 2) if count > 1 else np.zeros_like(best_index)
    following = np.minimum(inner + 1, count - 1)
    midpoint = 0.5 * (sorted_scores[rows, inner] + sorted_scores[rows, following])
    thresholds = np.where(best_index < 0, top + step,
                          np.where(best_index == count - 1, bottom - step, midpoint))
    return thresholds, best_index, order


def _stable_descending_order(
    score_matrix: NDArray[np.float64],
) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Row-wise order of ``argsort(-row, kind="stable")`` and the sorted rows.

    A quicksort is several times faster than the stable sort; the two can differ only where
    a row has tied scores, so only those rows are sorted again stably.
    """
    order = np.argsort(-score_matrix, axis=1)
    sorted_scores = np.take_along_axis(score_matrix, order, axis=1)
    tied = np.flatnonzero(np.any(sorted_scores[:, 1:] == sorted_scores[:, :-1], axis=1))
    if tied.size:
        order[tied] = np.argsort(-score_matrix[tied], axis=1, kind="stable")
        sorted_scores[tied] = np.take_along_axis(score_matrix[tied], order[tied], axis=1)
    return order, sorted_scores


def population_fitness_from_scores(
    e: ArrayLike,
    labels: ArrayLike,
    kind: FitnessKind,
    *,
    alpha2: float = 1.0,
    alpha3: float = 1e-5,
) -> NDArray[np.float64]:
    """E1/E2/E3 (METHOD.md section 5) of every row of already computed scores ``e``.

    Args:
        e: ``P x T`` scores.
        labels: Length-T labels, +1 or -1.
        kind: ``"E1"``, ``"E2"`` or ``"E3"``.
        alpha2: Weight of ``mu`` in E2.
        alpha3: Weight of ``mu / sigma`` in E3.

    Returns:
        Length-P fitness values, as :func:`method.fitness_from_scores` row by row.
    """
    check_kind(kind)
    return _fitness(*_checked_scores(e, labels), kind, alpha2, alpha3)


def _fitness(
    score_matrix: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    kind: str,
    alpha2: float,
    alpha3: float,
    safety: float = 0.0,
) -> NDArray[np.float64]:
    """:func:`population_fitness_from_scores` on already checked arrays.

    With ``safety > 0`` an image counts as correct (E1) only if its margin exceeds
    ``safety`` times the row's score range: the optimiser's view, robust to rounding.
    """
    margin = score_matrix - _split(score_matrix, label_vector)[0][:, None]
    positive = label_vector == 1
    floor: float | NDArray[np.float64] = 0.0
    if safety > 0.0:
        floor = safety * (score_matrix.max(axis=1) - score_matrix.min(axis=1))[:, None]
    e1 = np.count_nonzero(label_vector * margin > floor, axis=1).astype(np.float64)
    if kind == "E1":
        return e1
    mu = margin @ label_vector.astype(np.float64)
    if kind == "E2":
        return e1 + alpha2 * mu
    if not positive.any() or positive.all():
        return e1
    sigma = score_matrix[:, positive].std(axis=1) * score_matrix[:, ~positive].std(axis=1)
    safe_sigma = np.where(sigma == 0.0, 1.0, sigma)
    return np.where(sigma == 0.0, e1, e1 + alpha3 * mu / safe_sigma)


def population_fitness(
    a: ArrayLike,
    labels: ArrayLike,
    population: ArrayLike,
    kind: FitnessKind,
    *,
    alpha2: float = 1.0,
    alpha3: float = 1e-5,
) -> NDArray[np.float64]:
    """Fitness of every individual of ``population`` (``P x N`` weight vectors) on ``T x N``
    similarities ``a``; the other arguments as :func:`population_fitness_from_scores`.

    Returns:
        Length-P fitness values; :data:`method.WORST_FITNESS` for all-zero weights.
    """
    check_kind(kind)
    label_vector = as_labels(labels)
    weights = np.asarray(population, dtype=np.float64)
    score_matrix = population_scores(a, weights)
    if score_matrix.shape[1] != label_vector.size:
        raise OptimizationError(
            f"{score_matrix.shape[1]} images of similarities but {label_vector.size} labels")
    check_finite(score_matrix, "similarities or weights")
    return np.where(np.abs(weights).sum(axis=1) > 0.0,
                    _fitness(score_matrix, label_vector, kind, alpha2, alpha3), WORST_FITNESS)


def _population_fitness(
    sims: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    weights: NDArray[np.float64],
    kind: str,
    alpha2: float,
    alpha3: float,
    safety: float = 0.0,
) -> NDArray[np.float64]:
    """:func:`population_fitness` on already checked arrays (``safety``: see
    :func:`_fitness`)."""
    score_matrix, defined = _scores(sims, weights)
    values = _fitness(score_matrix, label_vector, kind, alpha2, alpha3, safety)
    return np.where(defined, values, WORST_FITNESS)
