"""The fast optimiser: the whole population's fitness per generation in a few array operations.

METHOD.md sections 4 and 5 vectorised over a population ``P x N`` of weight vectors:

- :func:`population_scores` -- every individual's scores with one matrix product;
- :func:`population_thresholds` -- Algorithm 1 for every individual at once (sort and
  cumulative sum along an axis), equal to :func:`clip_state_recognition.method.calc_threshold`
  bit for bit on the same scores, tie rules and the edge fixes included;
- :func:`population_fitness` -- E1/E2/E3 for every individual; E1 equals
  :func:`clip_state_recognition.method.fitness` exactly, E2/E3 to within the rounding of a
  different summation order (a few units in the last place).

:func:`optimize_fast` runs a genetic algorithm with the paper's operators (uniform init in
[-1, 1], blend crossover alpha 0.5 with probability 0.5, gaussian mutation sigma 0.5 / indpb
0.2 with probability 0.2, tournament of 3, clip to [-1, 1], 300 individuals) on that
vectorised fitness. :meth:`FastConfig.replica` is that GA and nothing else, 300 generations of
``eaSimple`` with a hall of fame, as paper mode. The default :class:`FastConfig` ("fast
mode") adds elitism, several independent populations (islands) for small problems, 100
generations, and a batched local search from the best individuals (coordinate, corner,
gradient-line, pair and gaussian moves); ``doc/PERFORMANCE.md`` compares it with paper mode
on the same data.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.method import (
    FITNESS_KINDS,
    WORST_FITNESS,
    FitnessKind,
    as_labels,
    calc_threshold,
    fitness,
    scores,
)

EDGE_STEP_FALLBACK = 1e-6
"""Edge step of :func:`method.calc_threshold` when the scores have no spread."""

POLISH_MIN_STEP = 1e-4
"""The local search after the GA stops when its step falls below this."""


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
    norms = np.abs(weights).sum(axis=1)
    safe = np.where(norms > 0.0, norms, 1.0)
    return (weights @ sims.T) / safe[:, None]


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
    label_vector = as_labels(labels)
    score_matrix = np.asarray(e, dtype=np.float64)
    if score_matrix.ndim != 2 or score_matrix.shape[1] != label_vector.size:
        raise OptimizationError(
            f"scores {score_matrix.shape} and labels {label_vector.shape} do not match (P x T)")
    if not np.all(np.isfinite(score_matrix)):
        raise OptimizationError("scores contain NaN or infinity")
    return _thresholds(score_matrix, label_vector)


def _thresholds(score_matrix: NDArray[np.float64],
                label_vector: NDArray[np.int64]) -> NDArray[np.float64]:
    """:func:`population_thresholds` on already checked arrays."""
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
    return np.where(best_index < 0, top + step,
                    np.where(best_index == count - 1, bottom - step, midpoint))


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
    if kind not in FITNESS_KINDS:
        raise OptimizationError(f"unknown fitness '{kind}': use one of {FITNESS_KINDS}")
    label_vector = as_labels(labels)
    score_matrix = np.asarray(e, dtype=np.float64)
    if score_matrix.ndim != 2 or score_matrix.shape[1] != label_vector.size:
        raise OptimizationError(
            f"scores {score_matrix.shape} and labels {label_vector.shape} do not match (P x T)")
    if not np.all(np.isfinite(score_matrix)):
        raise OptimizationError("scores contain NaN or infinity")
    return _fitness(score_matrix, label_vector, kind, alpha2, alpha3)


def _fitness(
    score_matrix: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    kind: str,
    alpha2: float,
    alpha3: float,
) -> NDArray[np.float64]:
    """:func:`population_fitness_from_scores` on already checked arrays."""
    margin = score_matrix - _thresholds(score_matrix, label_vector)[:, None]
    positive = label_vector == 1
    e1 = np.count_nonzero(label_vector * margin > 0, axis=1).astype(np.float64)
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
    """Fitness of every individual of ``population`` on similarities ``a``.

    Args:
        a: ``T x N`` similarities.
        labels: Length-T labels, +1 or -1.
        population: ``P x N`` weight vectors.
        kind: ``"E1"``, ``"E2"`` or ``"E3"``.
        alpha2: Weight of ``mu`` in E2.
        alpha3: Weight of ``mu / sigma`` in E3.

    Returns:
        Length-P fitness values; :data:`method.WORST_FITNESS` for all-zero weights.
    """
    if kind not in FITNESS_KINDS:
        raise OptimizationError(f"unknown fitness '{kind}': use one of {FITNESS_KINDS}")
    label_vector = as_labels(labels)
    weights = np.asarray(population, dtype=np.float64)
    score_matrix = population_scores(a, weights)
    if score_matrix.shape[1] != label_vector.size:
        raise OptimizationError(
            f"{score_matrix.shape[1]} images of similarities but {label_vector.size} labels")
    if not np.all(np.isfinite(score_matrix)):
        raise OptimizationError("similarities or weights contain NaN or infinity")
    return _population_fitness(np.asarray(a, dtype=np.float64), label_vector, weights, kind,
                               alpha2, alpha3)


def _population_fitness(
    sims: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    weights: NDArray[np.float64],
    kind: str,
    alpha2: float,
    alpha3: float,
) -> NDArray[np.float64]:
    """:func:`population_fitness` on already checked arrays."""
    norms = np.abs(weights).sum(axis=1)
    defined = norms > 0.0
    score_matrix = (weights @ sims.T) / np.where(defined, norms, 1.0)[:, None]
    values = _fitness(score_matrix, label_vector, kind, alpha2, alpha3)
    return np.where(defined, values, WORST_FITNESS)


@dataclass(frozen=True)
class FastConfig:
    """Settings of :func:`optimize_fast`.

    The operators and the population default to METHOD.md section 6; the generations to 100
    rather than 300, since elitism, islands and the local search reach a fitter result
    sooner (``doc/PERFORMANCE.md`` measures it against paper mode).

    Attributes:
        population: Individuals per generation.
        generations: Generations.
        crossover_probability: Probability that a pair is blended (``cxpb``).
        mutation_probability: Probability that an individual is mutated (``mutpb``).
        blend_alpha: ``alpha`` of the blend crossover.
        mutation_sigma: Standard deviation of the gaussian mutation.
        mutation_gene_probability: Probability that a gene of a mutated individual changes.
        tournament_size: Aspirants per tournament.
        elitism: Carry the best individual so far into each new generation.
        polish_iterations: Rounds of the local search on the best individual after the GA
            (0: none).
        polish_candidates: Gaussian candidates per start and local-search round.
        polish_starts: Starting points of the local search: the best individual ever seen
            and the fittest distinct ones of the last generation (at least one per island).
        islands: Independent populations evolved side by side in the same arrays (no
            migration); 0 chooses by problem size (:func:`auto_islands`).
        alpha2: Weight of ``mu`` in E2.
        alpha3: Weight of ``mu / sigma`` in E3.
    """

    population: int = 300
    generations: int = 100
    crossover_probability: float = 0.5
    mutation_probability: float = 0.2
    blend_alpha: float = 0.5
    mutation_sigma: float = 0.5
    mutation_gene_probability: float = 0.2
    tournament_size: int = 3
    elitism: bool = True
    polish_iterations: int = 200
    polish_candidates: int = 32
    polish_starts: int = 4
    islands: int = 0
    alpha2: float = 1.0
    alpha3: float = 1e-5

    @classmethod
    def replica(cls, **changes: object) -> FastConfig:
        """The paper's GA alone, 300 x 300, no elitism, islands or local search: ``eaSimple``
        with a hall of fame, in NumPy (a stand-in for paper mode with another random
        stream)."""
        return dataclasses.replace(
            cls(generations=300, elitism=False, polish_iterations=0, islands=1), **changes)


ISLAND_CELLS = 2048
"""Problems with fewer ``T x N`` cells than this get more islands (they are cheap)."""

MAX_ISLANDS = 4
"""Most islands :func:`auto_islands` chooses."""


def auto_islands(images: int, prompts: int) -> int:
    """Islands for a ``T x N`` problem: up to 4 for small ones, where the cost of a
    generation is Python overhead rather than arithmetic, 1 for large ones."""
    return int(max(1, min(MAX_ISLANDS, ISLAND_CELLS // max(images * prompts, 1))))


@dataclass(frozen=True)
class FastResult:
    """Outcome of :func:`optimize_fast`.

    Attributes:
        weights: Best weights found, in [-1, 1].
        threshold: ``C_thre`` by Algorithm 1 on the optimisation set.
        fitness: Fitness of ``weights``, recomputed by :func:`method.fitness`.
        kind: Fitness function used.
        seed: Seed of the run.
        seconds: Wall time of the run.
        evaluations: Fitness evaluations made.
        best_per_generation: Best fitness so far after each generation (and polish round).
    """

    weights: NDArray[np.float64]
    threshold: float
    fitness: float
    kind: str
    seed: int
    seconds: float
    evaluations: int
    best_per_generation: tuple[float, ...]


def optimize_fast(
    a: ArrayLike,
    labels: ArrayLike,
    *,
    kind: FitnessKind = "E2",
    config: FastConfig | None = None,
    seed: int = 0,
    progress: bool = False,
) -> FastResult:
    """Maximise ``kind`` over weights in [-1, 1] with the vectorised GA (and local search).

    Args:
        a: ``T x N`` similarities of the optimisation set.
        labels: Length-T labels, +1 or -1, both classes present.
        kind: Fitness ``"E1"``, ``"E2"`` or ``"E3"``.
        config: GA settings; :class:`FastConfig` defaults when ``None``.
        seed: Seed of NumPy's generator; equal seeds give equal results.
        progress: Show a progress bar over the generations (tqdm, on standard error).

    Returns:
        The best weights, their threshold and fitness.

    Raises:
        OptimizationError: on one-class labels, no prompts, mismatched shapes or bad settings.
    """
    settings = config or FastConfig()
    sims, label_vector = _checked_task(a, labels, kind, settings)
    started = time.perf_counter()
    rng = np.random.default_rng(seed)
    prompt_count = sims.shape[1]

    def evaluate(candidates: NDArray[np.float64]) -> NDArray[np.float64]:
        return _population_fitness(sims, label_vector, candidates, kind, settings.alpha2,
                                   settings.alpha3)

    islands = settings.islands or auto_islands(*sims.shape)
    size = settings.population
    population = rng.uniform(-1.0, 1.0, size=(islands, size, prompt_count))
    values = evaluate(population.reshape(-1, prompt_count)).reshape(islands, size)
    evaluations = islands * size
    rows = np.arange(islands)
    leaders = np.argmax(values, axis=1)
    best, best_value = population[rows, leaders].copy(), values[rows, leaders].copy()
    history: list[float] = []
    generations = range(settings.generations)
    if progress:
        from tqdm import tqdm

        generations = tqdm(generations, desc=f"fast GA ({kind})", unit="gen")
    for _ in generations:
        population = _next_generation(population, values, settings, rng)
        values = evaluate(population.reshape(-1, prompt_count)).reshape(islands, size)
        evaluations += islands * size
        if settings.elitism:
            worst = np.argmin(values, axis=1)
            population[rows, worst], values[rows, worst] = best, best_value
        leaders = np.argmax(values, axis=1)
        improved = values[rows, leaders] > best_value
        best[improved] = population[rows, leaders][improved]
        best_value[improved] = values[rows, leaders][improved]
        history.append(float(best_value.max()))
    if settings.polish_iterations > 0:
        starts, start_values = _distinct_best(population.reshape(-1, prompt_count),
                                              values.reshape(-1), best, best_value,
                                              max(settings.polish_starts, islands))
        best_point, best_fitness, polish_evaluations = _polish(
            starts, start_values, evaluate, settings, rng, history)
        evaluations += polish_evaluations
    else:
        leader = int(np.argmax(best_value))
        best_point, best_fitness = best[leader], float(best_value[leader])
    weights = np.clip(best_point, -1.0, 1.0)
    threshold = calc_threshold(scores(sims, weights), label_vector)
    final = fitness(sims, label_vector, weights, kind, settings.alpha2, settings.alpha3)
    return FastResult(weights=weights, threshold=threshold, fitness=final, kind=kind,
                      seed=seed, seconds=time.perf_counter() - started,
                      evaluations=evaluations, best_per_generation=tuple(history))


def _distinct_best(
    population: NDArray[np.float64],
    values: NDArray[np.float64],
    leaders: NDArray[np.float64],
    leader_values: NDArray[np.float64],
    count: int,
) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """Each island's best individual ever seen, then the fittest distinct ones of the last
    generation, ``count`` in all (fewer if the population has fewer distinct ones)."""
    chosen, chosen_values = list(leaders), list(leader_values)
    for index in np.argsort(-values, kind="stable"):
        if len(chosen) >= count:
            break
        if np.isfinite(values[index]) and not any(
                np.array_equal(population[index], point) for point in chosen):
            chosen.append(population[index])
            chosen_values.append(float(values[index]))
    return np.array(chosen), np.array(chosen_values, dtype=np.float64)


def _checked_task(
    a: ArrayLike, labels: ArrayLike, kind: str, settings: FastConfig,
) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    """Validate the inputs of :func:`optimize_fast`; return them as arrays."""
    if kind not in FITNESS_KINDS:
        raise OptimizationError(f"unknown fitness '{kind}': use one of {FITNESS_KINDS}")
    label_vector = as_labels(labels)
    sims = np.asarray(a, dtype=np.float64)
    if sims.ndim != 2 or sims.shape[0] != label_vector.size or sims.shape[1] == 0:
        raise OptimizationError(
            f"similarities {sims.shape} do not match {label_vector.size} labels (T x N, N > 0)")
    if not np.all(np.isfinite(sims)):
        raise OptimizationError("similarities contain NaN or infinity")
    if np.all(label_vector == label_vector[0]):
        raise OptimizationError(
            "the optimisation set has images of one state only: label some images of both "
            "states")
    if (settings.population < 2 or settings.generations < 0 or settings.tournament_size < 1
            or settings.islands < 0 or settings.polish_iterations < 0
            or settings.polish_starts < 1):
        raise OptimizationError(
            "fast GA settings need population >= 2, generations >= 0, tournament >= 1, "
            "islands >= 0, polish_iterations >= 0 and polish_starts >= 1")
    return sims, label_vector


def _next_generation(
    population: NDArray[np.float64],
    values: NDArray[np.float64],
    settings: FastConfig,
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """One ``eaSimple`` step on every island (``I x P x N``): tournament selection, then
    ``varAnd`` (blend crossover of neighbours 0-1, 2-3, ..., gaussian mutation) and clip."""
    islands, size, genes = population.shape
    aspirants = rng.integers(0, size, size=(islands, size * settings.tournament_size))
    aspirant_values = np.take_along_axis(values, aspirants, axis=1).reshape(
        islands, size, settings.tournament_size)
    aspirants = aspirants.reshape(islands, size, settings.tournament_size)
    winners = np.take_along_axis(aspirants, np.argmax(aspirant_values, axis=2)[..., None],
                                 axis=2)[..., 0]
    offspring = np.take_along_axis(population, winners[..., None], axis=1)
    pairs = size // 2
    first, second = offspring[:, 0:2 * pairs:2], offspring[:, 1:2 * pairs:2]
    blended = rng.random((islands, pairs, 1)) < settings.crossover_probability
    gamma = np.where(blended, (1.0 + 2.0 * settings.blend_alpha)
                     * rng.random((islands, pairs, genes)) - settings.blend_alpha, 0.0)
    offspring[:, 0:2 * pairs:2] = (1.0 - gamma) * first + gamma * second
    offspring[:, 1:2 * pairs:2] = gamma * first + (1.0 - gamma) * second
    flat = offspring.reshape(islands * size, genes)
    mutated = np.flatnonzero(rng.random(islands * size) < settings.mutation_probability)
    if mutated.size:
        hit_rows, hit_genes = np.nonzero(
            rng.random((mutated.size, genes)) < settings.mutation_gene_probability)
        flat[mutated[hit_rows], hit_genes] += rng.normal(
            0.0, settings.mutation_sigma, size=hit_rows.size)
    return np.clip(offspring, -1.0, 1.0, out=offspring)


def _polish(
    starts: NDArray[np.float64],
    start_values: NDArray[np.float64],
    evaluate: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    settings: FastConfig,
    rng: np.random.Generator,
    history: list[float],
) -> tuple[NDArray[np.float64], float, int]:
    """Batched local search from several starts at once; returns the best point reached.

    Each round evaluates one batch holding, for every start still searching: each weight
    moved up and down by the start's step ``h``; each weight set to -1, 0 or +1 (sparse and
    extreme weights, which E2's margin term -- linear in the L1-normalised direction --
    favours and a GA rarely hits); a line search along the finite-difference gradient of the
    previous round's moves (the smooth part of E2/E3); and gaussian moves of scale ``h``. A
    start moves to its best candidate if that improves it (rescaled to ``max |w| = 1``; the
    fitness does not change with the scale), else its ``h`` halves; it stops when ``h`` falls
    below :data:`POLISH_MIN_STEP`.
    """
    points = starts / np.abs(starts).max(axis=1, keepdims=True)
    values = start_values.astype(np.float64).copy()
    count, genes = points.shape
    steps = np.full(count, settings.mutation_sigma)
    gradients = np.zeros((count, genes))
    corners = np.array([-1.0, 0.0, 1.0])
    etas = np.geomspace(1e-3, 1.0, 12)
    gene_index = np.arange(genes)
    per_start = 5 * genes + etas.size + 2 * settings.polish_candidates
    evaluations = 0
    for _ in range(settings.polish_iterations):
        active = np.flatnonzero(steps >= POLISH_MIN_STEP)
        if active.size == 0:
            break
        batches = [_polish_candidates(points[s], steps[s], gradients[s], corners, etas,
                                      gene_index, settings.polish_candidates, rng)
                   for s in active]
        candidates = np.clip(np.vstack(batches), -1.0, 1.0)
        candidate_values = evaluate(candidates).reshape(active.size, per_start)
        evaluations += candidates.shape[0]
        candidates = candidates.reshape(active.size, per_start, genes)
        for row, s in enumerate(active):
            row_values = candidate_values[row]
            finite = np.where(np.isfinite(row_values), row_values, values[s])
            gradients[s] = (finite[0:2 * genes:2] - finite[1:2 * genes:2]) / (2.0 * steps[s])
            index = int(np.argmax(row_values))
            if row_values[index] > values[s]:
                chosen = candidates[row, index]
                points[s], values[s] = chosen / np.abs(chosen).max(), row_values[index]
            else:
                steps[s] *= 0.5
        history.append(float(values.max()))
    best = int(np.argmax(values))
    return points[best], float(values[best]), evaluations


def _polish_candidates(
    point: NDArray[np.float64],
    step: float,
    gradient: NDArray[np.float64],
    corners: NDArray[np.float64],
    etas: NDArray[np.float64],
    gene_index: NDArray[np.intp],
    gaussian_count: int,
    rng: np.random.Generator,
) -> NDArray[np.float64]:
    """One start's batch of :func:`_polish`: +-h moves (pairs first), corners, line, gaussian."""
    genes = point.size
    moves = np.repeat(point[None, :], 2 * genes, axis=0)
    moves[2 * gene_index, gene_index] += step
    moves[2 * gene_index + 1, gene_index] -= step
    extremes = np.repeat(point[None, :], 3 * genes, axis=0)
    extremes[np.arange(3 * genes), np.repeat(gene_index, 3)] = np.tile(corners, genes)
    norm = np.linalg.norm(gradient)
    direction = gradient / norm if norm > 0.0 else rng.normal(size=genes) / np.sqrt(genes)
    along = point[None, :] + etas[:, None] * direction[None, :]
    gaussian = point + rng.normal(0.0, step, size=(gaussian_count, genes))
    pairs = np.repeat(point[None, :], gaussian_count, axis=0)
    rows = np.arange(gaussian_count)
    first = rng.integers(0, genes, size=gaussian_count)
    second = (first + rng.integers(1, max(genes, 2), size=gaussian_count)) % genes
    pairs[rows, first] += step * rng.choice((-1.0, 1.0), size=gaussian_count)
    pairs[rows, second] += step * rng.uniform(-1.0, 1.0, size=gaussian_count)
    return np.vstack([moves, extremes, along, gaussian, pairs])
