"""The fast optimiser: the whole population's fitness per generation in a few array operations.

METHOD.md sections 4 and 5 vectorised over a population ``P x N`` of weight vectors:

- :func:`population_scores` -- every individual's scores with one matrix product;
- :func:`population_thresholds` -- Algorithm 1 for every individual at once (sort and
  cumulative sum along an axis), equal to :func:`clip_state_recognition.core.method.calc_threshold`
  bit for bit on the same scores, tie rules and the edge fixes included;
- :func:`population_fitness` -- E1/E2/E3 for every individual; E1 equals
  :func:`clip_state_recognition.core.method.fitness` exactly, E2/E3 to within the rounding of a
  different summation order (a few units in the last place).

:func:`optimize_fast` runs a genetic algorithm with the paper's operators (uniform init in
[-1, 1], blend crossover alpha 0.5 with probability 0.5, gaussian mutation sigma 0.5 / indpb
0.2 with probability 0.2, tournament of 3, clip to [-1, 1], 300 individuals) on that
vectorised fitness. :meth:`FastConfig.replica` is that GA and nothing else, 300 generations of
``eaSimple`` with a hall of fame, as paper mode. The default :class:`FastConfig` ("fast
mode") adds elitism, several independent populations (islands) for small problems, up to 100
generations, and then a batched local search from the best individuals (coordinate, corner,
pair and gaussian moves, and a projected-gradient walk along the edge of the region where E1
holds), an exact linear-programme step for E2 (:func:`_lp_candidates`, solved by SciPy's
HiGHS) and a Fisher-direction start for E3. ``doc/PERFORMANCE.md`` compares it with paper
mode on the same data: at least as fit in every measured case, 27x to 1000x faster.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.core.method import (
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

SAFE_MARGIN = 1e-9
"""Inside the optimiser an image counts as correct only if its margin exceeds this fraction
of the score range, so that E2's knife-edge optima (an image about to cross the threshold)
keep their E1 when the reference recomputes the fitness with other rounding."""

NEGLIGIBLE_WEIGHT = 1e-12
"""Weights smaller than this (rounding residue of the LP step) are set to zero."""

POLISH_MIN_STEP = 1e-4
"""A start of the local search after the GA stops when its step falls below this."""

POLISH_PATIENCE = 10
POLISH_TOLERANCE = 1e-6
"""The local search stops when :data:`POLISH_PATIENCE` rounds gained less than this
(relative to the fitness, or absolute below 1)."""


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
    return _split(score_matrix, label_vector)[0]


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
    safety: float = 0.0,
) -> NDArray[np.float64]:
    """:func:`population_fitness_from_scores` on already checked arrays.

    With ``safety > 0`` an image counts as correct (E1) only if its margin exceeds
    ``safety`` times the row's score range: the optimiser's view, robust to rounding.
    """
    margin = score_matrix - _thresholds(score_matrix, label_vector)[:, None]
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
    safety: float = 0.0,
) -> NDArray[np.float64]:
    """:func:`population_fitness` on already checked arrays (``safety``: see
    :func:`_fitness`)."""
    norms = np.abs(weights).sum(axis=1)
    defined = norms > 0.0
    score_matrix = (weights @ sims.T) / np.where(defined, norms, 1.0)[:, None]
    values = _fitness(score_matrix, label_vector, kind, alpha2, alpha3, safety)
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
        polish_candidates: Gaussian (and as many two-weight) moves per start and round of
            the local search.
        polish_starts: Starting points of the local search: the best individuals ever seen
            (one per island) and the fittest distinct ones of the last generation; with E3
            the Fisher discriminant direction is one more.
        islands: Independent populations evolved side by side in the same arrays (no
            migration); 0 chooses by problem size (:func:`auto_islands`).
        stall_generations: Stop the GA after this many generations without improvement
            (0: never). With E1 the GA also stops once every image is correct (E1 = T, the
            maximum).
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
    polish_iterations: int = 60
    polish_candidates: int = 16
    polish_starts: int = 1
    islands: int = 0
    stall_generations: int = 30
    alpha2: float = 1.0
    alpha3: float = 1e-5

    @classmethod
    def replica(cls, **changes: Any) -> FastConfig:
        """The paper's GA alone, 300 x 300, no elitism, islands or local search: ``eaSimple``
        with a hall of fame, in NumPy (a stand-in for paper mode with another random
        stream; like all of :func:`optimize_fast` it counts an image correct only above a
        margin of :data:`SAFE_MARGIN` of the score range, which random GA weights
        practically never come near)."""
        return dataclasses.replace(
            cls(generations=300, elitism=False, polish_iterations=0, islands=1,
                stall_generations=0), **changes)


ISLAND_CELLS = 1024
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
                                   settings.alpha3, SAFE_MARGIN)

    islands = settings.islands or auto_islands(*sims.shape)
    size = settings.population
    population = rng.uniform(-1.0, 1.0, size=(islands, size, prompt_count))
    values = evaluate(population.reshape(-1, prompt_count)).reshape(islands, size)
    evaluations = islands * size
    rows = np.arange(islands)
    leaders = np.argmax(values, axis=1)
    best, best_value = population[rows, leaders].copy(), values[rows, leaders].copy()
    history: list[float] = []
    stalled = 0
    generations: Iterable[int] = range(settings.generations)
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
        stalled = stalled + 1 if len(history) > 1 and history[-1] <= history[-2] else 0
        if kind == "E1" and history[-1] >= label_vector.size:
            break
        if settings.stall_generations and stalled >= settings.stall_generations:
            break
    if settings.polish_iterations > 0:
        starts, start_values = _distinct_best(population.reshape(-1, prompt_count),
                                              values.reshape(-1), best, best_value,
                                              settings.polish_starts)
        walk = (None if kind == "E1" else _edge_walk_factory(
            sims, label_vector, kind, settings.alpha2, settings.alpha3))
        exact = kind == "E2" and settings.alpha2 > 0.0
        if kind == "E3":
            fisher = _fisher_start(sims, label_vector)
            starts = np.vstack([starts, fisher[None, :]])
            start_values = np.append(start_values, evaluate(fisher[None, :]))
            evaluations += 1
        if exact:
            for index, start in enumerate(starts):
                starts[index], start_values[index], used = _lp_step(
                    start, float(start_values[index]), sims, label_vector, evaluate)
                evaluations += used
        best_point, best_fitness, polish_evaluations = _polish(
            starts, start_values, evaluate, settings, rng, history, walk)
        evaluations += polish_evaluations
        if exact:
            polished = best_point
            best_point, best_fitness, used = _lp_step(best_point, best_fitness, sims,
                                                      label_vector, evaluate)
            evaluations += used
            history.append(best_fitness)
            best_point = _robust_choice((best_point, polished), sims, label_vector, kind,
                                        settings)
    else:
        leader = int(np.argmax(best_value))
        best_point, best_fitness = best[leader], float(best_value[leader])
    weights = np.clip(best_point, -1.0, 1.0)
    weights[np.abs(weights) < NEGLIGIBLE_WEIGHT] = 0.0
    if not np.any(weights):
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
    """``count`` starts: the islands' best individuals ever seen, fittest first, then the
    fittest distinct ones of the last generation (fewer if there are fewer distinct ones)."""
    ranked = np.argsort(-leader_values, kind="stable")[:count]
    chosen, chosen_values = list(leaders[ranked]), list(leader_values[ranked])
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
    walk: Callable[[NDArray[np.float64]], NDArray[np.float64]] | None = None,
) -> tuple[NDArray[np.float64], float, int]:
    """Batched local search from several starts at once; returns the best point reached.

    Each round evaluates one batch holding, for every start still searching: each weight
    moved up and down by the start's step ``h`` (with a ``walk``, only every
    :data:`CORNER_EVERY` rounds); every :data:`CORNER_EVERY` rounds, each weight set to -1, 0
    or +1 (sparse and extreme weights, which E2's margin term -- linear
    in the L1-normalised direction -- favours and a GA rarely hits); gaussian moves of scale
    ``h`` and moves of two weights at once; and ``walk(point)``'s candidates when given (for
    E2/E3, steps along the edge of the region where E1 holds). A start moves to its best
    candidate if that improves it (scaled to ``max |w| = 1``: the fitness does not change
    with the scale), else its ``h`` halves; it stops when ``h`` falls below
    :data:`POLISH_MIN_STEP`.
    """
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
        ends = np.cumsum([batch.shape[0] for batch in batches])
        candidates = np.vstack(batches)
        candidates /= np.maximum(np.abs(candidates).max(axis=1, keepdims=True), 1.0)
        candidate_values = evaluate(candidates)
        evaluations += candidates.shape[0]
        for start, end, size in zip(active, ends, (batch.shape[0] for batch in batches)):
            block = candidate_values[end - size:end]
            index = int(np.argmax(block))
            if block[index] > values[start]:
                chosen = candidates[end - size + index]
                points[start], values[start] = chosen / np.abs(chosen).max(), block[index]
            else:
                steps[start] *= 0.5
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
"""Extra edge-walk steps after each round of the local search (cheap: few candidates)."""


def _walk_on(
    points: NDArray[np.float64],
    values: NDArray[np.float64],
    active: NDArray[np.intp],
    walk: Callable[[NDArray[np.float64]], NDArray[np.float64]],
    evaluate: Callable[[NDArray[np.float64]], NDArray[np.float64]],
) -> int:
    """Up to :data:`WALK_SUBSTEPS` edge-walk steps for the ``active`` starts, in place;
    returns the evaluations made."""
    evaluations = 0
    for _ in range(WALK_SUBSTEPS):
        batches = [walk(points[start]) for start in active]
        size = batches[0].shape[0]
        candidates = np.vstack(batches)
        candidates /= np.maximum(np.abs(candidates).max(axis=1, keepdims=True), 1.0)
        candidate_values = evaluate(candidates).reshape(active.size, size)
        evaluations += candidates.shape[0]
        moved = False
        for row, start in enumerate(active):
            index = int(np.argmax(candidate_values[row]))
            if candidate_values[row, index] > values[start]:
                chosen = candidates[row * size + index]
                points[start] = chosen / np.abs(chosen).max()
                values[start] = candidate_values[row, index]
                moved = True
        if not moved:
            break
    return evaluations


def _polish_moves(
    point: NDArray[np.float64],
    step: float,
    random_count: int,
    rng: np.random.Generator,
    *,
    coordinates: bool,
    corners: bool,
) -> list[NDArray[np.float64]]:
    """One start's moves for :func:`_polish`: +-h per weight, corners, gaussian, pairs."""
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


def _edge_walk_factory(
    sims: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    kind: str,
    alpha2: float,
    alpha3: float,
) -> Callable[[NDArray[np.float64]], NDArray[np.float64]]:
    """Candidates that climb the smooth term of E2/E3 along the edge of the current E1 region.

    The optimum of E2 (E1 + alpha2 mu) or E3 (E1 + alpha3 mu / sigma) lies where some
    image's margin ``y_t (e_t - C)`` is about to turn negative: moving a weight or two there
    loses an image (E1 drops by one), so a coordinate search stalls on that edge. With the
    Algorithm 1 split held fixed, ``mu``, ``sigma`` and the margins are smooth in the weights
    (on the current support: the L1 norm has a kink where a weight is zero, so zero weights
    stay zero here; the coordinate moves add weights). This walks along the gradient of the
    smooth term projected onto the null space of the gradients of the margins that are
    nearly zero (gradient projection), for several tolerances of "nearly" and step sizes.
    """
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


def _ratio_gradient(
    e: NDArray[np.float64],
    score_gradients: NDArray[np.float64],
    positive: NDArray[np.bool_],
    mu: float,
    mu_gradient: NDArray[np.float64],
) -> NDArray[np.float64]:
    """Gradient of ``mu / sigma`` (``sigma`` = product of the within-class standard
    deviations, as in E3); zero where ``sigma`` is 0 or a class is empty."""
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


LP_BLENDS = np.geomspace(1e-6, 0.5, 20)
"""Fractions of the current point mixed into the LP optimum to step off its knife edge."""

LinearProgramSolver = Callable[
    [NDArray[np.float64], NDArray[np.float64], NDArray[np.float64]], "NDArray[np.float64] | None"]
"""``solve(objective, constraints, bounds)``: maximise ``objective . x`` subject to
``constraints @ x <= bounds`` and ``x >= 0`` (:func:`linprog_max`)."""


FISHER_RIDGE = 1e-3
"""Ridge (relative to the mean within-class variance) of :func:`_fisher_start`."""


def _fisher_start(sims: NDArray[np.float64], label_vector: NDArray[np.int64]
                  ) -> NDArray[np.float64]:
    """A start for E3's local search: the (ridge-regularised) Fisher discriminant direction,
    which maximises the between-class distance over the within-class spread, as E3's
    ``mu / sigma`` term does; scaled to ``max |w| = 1``."""
    positive = label_vector == 1
    deviations = np.vstack([sims[positive] - sims[positive].mean(axis=0),
                            sims[~positive] - sims[~positive].mean(axis=0)])
    scatter = deviations.T @ deviations / deviations.shape[0]
    ridge = FISHER_RIDGE * max(float(np.trace(scatter)) / scatter.shape[0], 1e-12)
    direction = np.linalg.solve(scatter + ridge * np.eye(scatter.shape[0]),
                                sims[positive].mean(axis=0) - sims[~positive].mean(axis=0))
    largest = np.abs(direction).max()
    return direction / largest if largest > 0.0 else np.ones(sims.shape[1])


def _robust_choice(
    points: tuple[NDArray[np.float64], ...],
    sims: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    kind: FitnessKind,
    settings: FastConfig,
) -> NDArray[np.float64]:
    """The first of ``points`` that is fittest by :func:`method.fitness` itself.

    Points next to an edge can lose an image to rounding (a matrix product and a
    matrix-vector product round differently); the reference decides.
    """
    values = [fitness(sims, label_vector, point, kind, settings.alpha2, settings.alpha3)
              for point in points]
    return points[int(np.argmax(values))]


def _lp_step(
    point: NDArray[np.float64],
    value: float,
    sims: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    evaluate: Callable[[NDArray[np.float64]], NDArray[np.float64]],
) -> tuple[NDArray[np.float64], float, int]:
    """Move ``point`` to the fittest of :func:`_lp_candidates` if that improves it."""
    candidates = _lp_candidates(point, sims, label_vector)
    values = evaluate(candidates)
    index = int(np.argmax(values))
    if values[index] > value:
        return candidates[index] / np.abs(candidates[index]).max(), float(values[index]), len(
            values)
    return point, value, len(values)


def _lp_candidates(
    point: NDArray[np.float64],
    sims: NDArray[np.float64],
    label_vector: NDArray[np.int64],
    *,
    solve: LinearProgramSolver | None = None,
) -> NDArray[np.float64]:
    """E2's exact optimum among weights that keep ``point``'s correct images correct.

    With ``u = w / |w|_1`` and a free threshold ``C``, E2's margin sum ``mu`` is linear and
    "image t stays correct" is ``y_t (a_t . u - C) >= 0``: a linear programme in
    ``u = u+ - u-`` (``sum(u+ + u-) <= 1``) and ``C = C+ - C-``, solved by
    ``solve`` (default :func:`linprog_max`; similarities centred per prompt, an equivalent
    and better conditioned form). Its optimum sits on the edge (some margin exactly 0, which
    E1 does not count), so the candidates are blends ``(1 - eps) u* + eps u`` with the current
    point for :data:`LP_BLENDS`; the caller keeps the fittest. E2 itself uses Algorithm 1's
    threshold, equal to the free one's effect when the classes are balanced (``sum(y) = 0``)
    and close to it otherwise.
    """
    count, genes = sims.shape
    current = point / np.abs(point).sum()
    e = sims @ current
    threshold = _thresholds(e[None, :], label_vector)[0]
    labels = label_vector.astype(np.float64)
    kept = labels * (e - threshold) > 0.0
    centred = sims - sims.mean(axis=0)
    kept_rows = -labels[kept, None] * np.hstack(
        [centred[kept], -centred[kept], -np.ones((kept.sum(), 1)), np.ones((kept.sum(), 1))])
    norm_row = np.concatenate([np.ones(2 * genes), [0.0, 0.0]])[None, :]
    gain = labels @ centred
    objective = np.concatenate([gain, -gain, [-labels.sum(), labels.sum()]])
    solution = (solve or linprog_max)(objective, np.vstack([kept_rows, norm_row]),
                                      np.concatenate([np.zeros(kept.sum()), [1.0]]))
    if solution is None:
        return current[None, :]
    optimum = solution[:genes] - solution[genes:2 * genes]
    return (1.0 - LP_BLENDS)[:, None] * optimum[None, :] + LP_BLENDS[:, None] * current[None, :]


def linprog_max(
    objective: NDArray[np.float64],
    constraints: NDArray[np.float64],
    bounds: NDArray[np.float64],
) -> NDArray[np.float64] | None:
    """Maximise ``objective . x`` subject to ``constraints @ x <= bounds``, ``x >= 0``.

    Solved by :func:`scipy.optimize.linprog` (HiGHS). Returns ``x``, or ``None`` if HiGHS
    finds no optimum (unbounded, or stopped at its iteration limit).
    """
    # Imported here: the encoder server's environment (numpy 1.26) loads this package's
    # CLI but cannot import scipy 1.18.
    from scipy.optimize import linprog

    result = linprog(-objective, A_ub=constraints, b_ub=bounds, bounds=(0.0, None),
                     method="highs")
    if result.status != 0 or result.x is None:
        return None
    return np.asarray(result.x, dtype=np.float64)
