"""Checked entry points to ``optimizer.population`` for the tests that compare it with
``core.method`` (the optimiser calls the unchecked functions itself)."""

from __future__ import annotations

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.method import FitnessKind, as_labels, check_finite, check_kind
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.optimizer.population import (_fitness, _population_fitness,
                                                                 _scores, _split)

def population_scores(a: ArrayLike, population: ArrayLike) -> NDArray[np.float64]:
    """``P x T`` scores of ``T x N`` similarities under ``P x N`` weights (zero rows: 0)."""
    sims = np.asarray(a, dtype=np.float64)
    weights = np.asarray(population, dtype=np.float64)
    if sims.ndim != 2 or weights.ndim != 2 or weights.shape[1] != sims.shape[1]:
        raise OptimizationError(
            f"similarities {sims.shape} and population {weights.shape} do not match "
            "(T x N, P x N)")
    return _scores(sims, weights)[0]


def checked_scores(e: ArrayLike, labels: ArrayLike
                   ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    label_vector = as_labels(labels)
    score_matrix = np.asarray(e, dtype=np.float64)
    if score_matrix.ndim != 2 or score_matrix.shape[1] != label_vector.size:
        raise OptimizationError(
            f"scores {score_matrix.shape} and labels {label_vector.shape} do not match (P x T)")
    check_finite(score_matrix, "scores")
    return score_matrix, label_vector


def population_thresholds(e: ArrayLike, labels: ArrayLike) -> NDArray[np.float64]:
    """Algorithm 1 for every row of ``P x T`` scores: ``calc_threshold`` row by row."""
    return _split(*checked_scores(e, labels))[0]


def population_fitness_from_scores(e: ArrayLike, labels: ArrayLike, kind: FitnessKind, *,
                                   alpha2: float = 1.0, alpha3: float = 1e-5
                                   ) -> NDArray[np.float64]:
    """E1/E2/E3 of every row of ``P x T`` scores, as ``method.fitness_from_scores``."""
    check_kind(kind)
    return _fitness(*checked_scores(e, labels), kind, alpha2, alpha3)


def population_fitness(a: ArrayLike, labels: ArrayLike, population: ArrayLike, kind: FitnessKind,
                       *, alpha2: float = 1.0, alpha3: float = 1e-5) -> NDArray[np.float64]:
    """Fitness of ``P x N`` weights on ``T x N`` similarities (all zero: ``WORST_FITNESS``)."""
    check_kind(kind)
    label_vector = as_labels(labels)
    weights = np.asarray(population, dtype=np.float64)
    score_matrix = population_scores(a, weights)
    if score_matrix.shape[1] != label_vector.size:
        raise OptimizationError(
            f"{score_matrix.shape[1]} images of similarities but {label_vector.size} labels")
    check_finite(score_matrix, "similarities or weights")
    return _population_fitness(np.asarray(a, dtype=np.float64), label_vector, weights, kind,
                               alpha2, alpha3)
