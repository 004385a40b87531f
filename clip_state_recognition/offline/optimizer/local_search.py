"""The fast optimiser's local search after the GA, and E2/E3's walk along E1's edge."""

from __future__ import annotations

from collections.abc import Callable
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.offline.optimizer.population import _split

ArrayFunction = Callable[[NDArray[np.float64]], NDArray[np.float64]]
"""``evaluate(candidates)`` (one fitness per row) or ``walk(point)`` (candidate rows)."""


class PolishSettings(Protocol):
    """The settings :func:`_polish` reads (a :class:`.fast.FastConfig` has them)."""

    @property
    def mutation_sigma(self) -> float: ...
    @property
    def polish_iterations(self) -> int: ...
    @property
    def polish_candidates(self) -> int: ...


POLISH_MIN_STEP = 1e-4
"""A start of the local search stops when its step falls below this."""
POLISH_PATIENCE = 10
POLISH_TOLERANCE = 1e-6
"""The search stops when ``POLISH_PATIENCE`` rounds gained less than this (relative)."""


def _polish(starts: NDArray[np.float64], start_values: NDArray[np.float64],
            evaluate: ArrayFunction, settings: PolishSettings, rng: np.random.Generator,
            history: list[float], walk: ArrayFunction | None = None
            ) -> tuple[NDArray[np.float64], float, int]:
    """Batched local search from several starts; returns the best point, its value, evaluations."""
    points = starts / np.abs(starts).max(axis=1, keepdims=True)
    values = start_values.astype(np.float64).copy()
    steps = np.full(points.shape[0], settings.mutation_sigma)
    evaluations = 0
    for round_index in range(settings.polish_iterations):
        active = np.flatnonzero(steps >= POLISH_MIN_STEP)
        if active.size == 0:
            break
        batches = []
        for start in active:
            full_round = walk is None or round_index % CORNER_EVERY == 0
            parts = _polish_moves(points[start], steps[start], settings.polish_candidates,
                                  rng, coordinates=full_round,
                                  corners=round_index % CORNER_EVERY == 0)
            if walk is not None:
                parts.append(walk(points[start]))
            batches.append(np.vstack(parts))
        improved, used = _move_to_best(points, values, active, batches, evaluate)
        steps[active[~improved]] *= 0.5
        evaluations += used
        if walk is not None:
            evaluations += _walk_on(points, values, active, walk, evaluate)
        history.append(float(values.max()))
        if len(history) > POLISH_PATIENCE and history[-1] - history[-1 - POLISH_PATIENCE] <= (
                POLISH_TOLERANCE * max(1.0, abs(history[-1]))):
            break
    best = int(np.argmax(values))
    return points[best], float(values[best]), evaluations


CORNER_EVERY = 4
"""The local search tries every weight at -1, 0 and +1 once in this many rounds."""
WALK_SUBSTEPS = 2
"""Extra edge-walk steps after each round of the local search."""


def _move_to_best(points: NDArray[np.float64], values: NDArray[np.float64],
                  active: NDArray[np.intp], batches: list[NDArray[np.float64]],
                  evaluate: ArrayFunction) -> tuple[NDArray[np.bool_], int]:
    """Move each ``active`` start in place to its batch's fittest candidate if better."""
    sizes = [batch.shape[0] for batch in batches]
    ends = np.cumsum(sizes)
    candidates = np.vstack(batches)
    candidates /= np.maximum(np.abs(candidates).max(axis=1, keepdims=True), 1.0)
    candidate_values = evaluate(candidates)
    improved = np.zeros(active.size, dtype=bool)
    for row, (start, end, size) in enumerate(zip(active, ends, sizes)):
        block = candidate_values[end - size:end]
        index = int(np.argmax(block))
        if block[index] > values[start]:
            chosen = candidates[end - size + index]
            points[start], values[start] = chosen / np.abs(chosen).max(), block[index]
            improved[row] = True
    return improved, candidates.shape[0]


def _walk_on(points: NDArray[np.float64], values: NDArray[np.float64], active: NDArray[np.intp],
             walk: ArrayFunction, evaluate: ArrayFunction) -> int:
    """Up to :data:`WALK_SUBSTEPS` edge-walk steps in place; returns the evaluations made."""
    evaluations = 0
    for _ in range(WALK_SUBSTEPS):
        improved, used = _move_to_best(points, values, active,
                                       [walk(points[start]) for start in active], evaluate)
        evaluations += used
        if not improved.any():
            break
    return evaluations


def _polish_moves(point: NDArray[np.float64], step: float, random_count: int,
                  rng: np.random.Generator, *, coordinates: bool,
                  corners: bool) -> list[NDArray[np.float64]]:
    """One start's moves: +-h per weight, corners, gaussian, pairs."""
    genes = point.size
    gene_index = np.arange(genes)
    parts = []
    if coordinates:
        moves = np.repeat(point[None, :], 2 * genes, axis=0)
        moves[2 * gene_index, gene_index] += step
        moves[2 * gene_index + 1, gene_index] -= step
        parts.append(moves)
    if corners:
        extremes = np.repeat(point[None, :], 3 * genes, axis=0)
        extremes[np.arange(3 * genes), np.repeat(gene_index, 3)] = np.tile(
            np.array([-1.0, 0.0, 1.0]), genes)
        parts.append(extremes)
    parts.append(point + rng.normal(0.0, step, size=(random_count, genes)))
    pairs = np.repeat(point[None, :], random_count, axis=0)
    rows = np.arange(random_count)
    first = rng.integers(0, genes, size=random_count)
    second = (first + rng.integers(1, max(genes, 2), size=random_count)) % genes
    pairs[rows, first] += step * rng.choice((-1.0, 1.0), size=random_count)
    pairs[rows, second] += step * rng.uniform(-1.0, 1.0, size=random_count)
    parts.append(pairs)
    return parts


WALK_TOLERANCES = (1e-7, 1e-5, 1e-3, 1e-1)
"""Margins (relative to the score spread) under which an image counts as on the edge."""
WALK_STEPS = np.geomspace(1e-5, 0.3, 10)
"""Step sizes of the edge walk (weights are scaled to ``max |w| = 1``)."""


def _edge_walk_factory(sims: NDArray[np.float64], label_vector: NDArray[np.int64], kind: str,
                       alpha2: float, alpha3: float) -> ArrayFunction:
    """Candidates that climb the smooth term of E2/E3 along the edge of the current E1 region."""
    labels = label_vector.astype(np.float64)
    label_sum = float(labels.sum())
    count = labels.size
    positive = label_vector == 1

    def walk(point: NDArray[np.float64]) -> NDArray[np.float64]:
        norm = np.abs(point).sum()
        candidates = np.repeat(point[None, :], len(WALK_TOLERANCES) * WALK_STEPS.size, axis=0)
        if norm == 0.0 or count < 2:
            return candidates
        signs = np.sign(point)
        e = sims @ point / norm
        threshold, best_index, order = (part[0] for part in _split(e[None, :], label_vector))
        score_gradients = (sims - e[:, None] * signs[None, :]) / norm
        top, bottom = order[0], order[-1]
        edge = (score_gradients[top] - score_gradients[bottom]) / (2.0 * (count - 1))
        if best_index < 0:
            threshold_gradient = score_gradients[top] + edge
        elif best_index == count - 1:
            threshold_gradient = score_gradients[bottom] - edge
        else:
            threshold_gradient = 0.5 * (score_gradients[order[best_index]]
                                        + score_gradients[order[best_index + 1]])
        margins = labels * (e - threshold)
        mu_gradient = labels @ score_gradients - label_sum * threshold_gradient
        if kind == "E2":
            ascent = alpha2 * mu_gradient
        else:
            ascent = _ratio_gradient(e, score_gradients, positive, float(margins.sum()),
                                     mu_gradient) * alpha3
        support = signs != 0.0
        ascent = ascent * support
        margin_gradients = (labels[:, None] * (score_gradients - threshold_gradient[None, :])
                            * support[None, :])
        spread = max(float(e.max() - e.min()), 1e-12)
        for row, tolerance in enumerate(WALK_TOLERANCES):
            tight = (margins > 0.0) & (margins < tolerance * spread)
            direction = ascent
            if tight.any():
                constraints = margin_gradients[tight]
                coefficients = np.linalg.lstsq(constraints @ constraints.T,
                                               constraints @ ascent, rcond=None)[0]
                direction = ascent - constraints.T @ coefficients
            length = np.linalg.norm(direction)
            if length > 0.0:
                block = slice(row * WALK_STEPS.size, (row + 1) * WALK_STEPS.size)
                candidates[block] += WALK_STEPS[:, None] * (direction / length)[None, :]
        return candidates

    return walk


def _ratio_gradient(e: NDArray[np.float64], score_gradients: NDArray[np.float64],
                    positive: NDArray[np.bool_], mu: float,
                    mu_gradient: NDArray[np.float64]) -> NDArray[np.float64]:
    """Gradient of E3's ``mu / sigma``; zero where ``sigma`` is 0 or a class is empty."""
    if not positive.any() or positive.all():
        return np.zeros_like(mu_gradient)
    spreads, spread_gradients = [], []
    for members in (positive, ~positive):
        deviation = e[members] - e[members].mean()
        spread = float(np.sqrt(np.mean(deviation ** 2)))
        spreads.append(spread)
        spread_gradients.append(deviation @ score_gradients[members] / (members.sum() * spread)
                                if spread > 0.0 else np.zeros_like(mu_gradient))
    sigma = spreads[0] * spreads[1]
    if sigma == 0.0:
        return np.zeros_like(mu_gradient)
    sigma_gradient = spreads[1] * spread_gradients[0] + spreads[0] * spread_gradients[1]
    return mu_gradient / sigma - mu * sigma_gradient / sigma ** 2
