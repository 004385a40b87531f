"""Scores, Algorithm 1 thresholds and E1/E2/E3 of a ``P x N`` population at once.

Thresholds and E1 equal :mod:`clip_state_recognition.core.method`'s bit for bit, E2/E3 to
within rounding.
"""

from __future__ import annotations

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.method import WORST_FITNESS

EDGE_STEP_FALLBACK = 1e-6
"""Edge step of :func:`method.calc_threshold` when the scores have no spread."""
SAFE_MARGIN = 1e-9
"""Fraction of the score range a margin must exceed to count as correct in the optimiser."""


def _scores(sims: NDArray[np.float64], weights: NDArray[np.float64]
            ) -> tuple[NDArray[np.float64], NDArray[np.bool_]]:
    """Scores and which rows have weights not all zero."""
    norms = np.abs(weights).sum(axis=1)
    defined = norms > 0.0
    return (weights @ sims.T) / np.where(defined, norms, 1.0)[:, None], defined


def _split(score_matrix: NDArray[np.float64], label_vector: NDArray[np.int64]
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


def _stable_descending_order(score_matrix: NDArray[np.float64]
                             ) -> tuple[NDArray[np.intp], NDArray[np.float64]]:
    """Row-wise ``argsort(-row, kind="stable")`` (quicksort, stable only for tied rows)."""
    order = np.argsort(-score_matrix, axis=1)
    sorted_scores = np.take_along_axis(score_matrix, order, axis=1)
    tied = np.flatnonzero(np.any(sorted_scores[:, 1:] == sorted_scores[:, :-1], axis=1))
    if tied.size:
        order[tied] = np.argsort(-score_matrix[tied], axis=1, kind="stable")
        sorted_scores[tied] = np.take_along_axis(score_matrix[tied], order[tied], axis=1)
    return order, sorted_scores


def _fitness(score_matrix: NDArray[np.float64], label_vector: NDArray[np.int64], kind: str,
             alpha2: float, alpha3: float, safety: float = 0.0) -> NDArray[np.float64]:
    """E1/E2/E3 of ``P x T`` scores; E1 counts margins above ``safety`` x the score range."""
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


def _population_fitness(sims: NDArray[np.float64], label_vector: NDArray[np.int64],
                        weights: NDArray[np.float64], kind: str, alpha2: float, alpha3: float,
                        safety: float = 0.0) -> NDArray[np.float64]:
    """Fitness of ``P x N`` weights (all zero: ``WORST_FITNESS``); ``safety``: :func:`_fitness`."""
    score_matrix, defined = _scores(sims, weights)
    values = _fitness(score_matrix, label_vector, kind, alpha2, alpha3, safety)
    return np.where(defined, values, WORST_FITNESS)
