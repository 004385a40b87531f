"""The fast optimiser: a genetic algorithm on the vectorised fitness of :mod:`.population`.

:meth:`FastConfig.replica` is the paper's GA (METHOD.md section 6) alone. The default
("fast mode") adds elitism, islands, a local search (:mod:`.local_search`), an exact LP step
for E2 (:mod:`.lp_step`) and a Fisher-direction start for E3.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Iterable
from dataclasses import dataclass
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.core.method import (FitnessKind, as_labels, calc_threshold,
                                                check_finite, check_kind, fitness, scores)
from clip_state_recognition.offline.optimizer.local_search import _edge_walk_factory, _polish
from clip_state_recognition.offline.optimizer.lp_step import _lp_step
from clip_state_recognition.offline.optimizer.population import SAFE_MARGIN, _population_fitness

NEGLIGIBLE_WEIGHT = 1e-12
"""Weights smaller than this (rounding residue of the LP step) are set to zero."""


@dataclass(frozen=True)
class FastConfig:
    """Settings of :func:`optimize_fast`: METHOD.md section 6's operators, 100 generations.

    Attributes:
        mutation_gene_probability: Probability that a gene of a mutated individual changes.
        polish_iterations: Rounds of the local search after the GA (0: none).
        polish_candidates: Gaussian (and as many two-weight) moves per start and round.
        polish_starts: Starts of the local search (E3 adds the Fisher direction).
        islands: Populations evolved side by side without migration; 0: :func:`auto_islands`.
        stall_generations: Stop after this many generations without improvement (0: never);
            with E1 the GA also stops once every image is correct.
        alpha2, alpha3: Weights of ``mu`` in E2 and of ``mu / sigma`` in E3.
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
        """The paper's GA alone (300 x 300, ``eaSimple`` with a hall of fame) in NumPy."""
        return dataclasses.replace(
            cls(generations=300, elitism=False, polish_iterations=0, islands=1,
                stall_generations=0), **changes)


ISLAND_CELLS = 1024
"""Problems with fewer ``T x N`` cells than this get more islands (they are cheap)."""
MAX_ISLANDS = 4


def auto_islands(images: int, prompts: int) -> int:
    """Islands for a ``T x N`` problem: up to 4 for small ones, 1 for large ones."""
    return int(max(1, min(MAX_ISLANDS, ISLAND_CELLS // max(images * prompts, 1))))


@dataclass(frozen=True)
class FastResult:
    """Outcome of :func:`optimize_fast`; ``best_per_generation`` includes polish rounds."""

    weights: NDArray[np.float64]
    threshold: float
    fitness: float
    kind: str
    seed: int
    seconds: float
    evaluations: int
    best_per_generation: tuple[float, ...]


def optimize_fast(a: ArrayLike, labels: ArrayLike, *, kind: FitnessKind = "E2",
                  config: FastConfig | None = None, seed: int = 0,
                  progress: bool = False) -> FastResult:
    """Maximise ``kind`` over weights in [-1, 1] with the vectorised GA (seeded: reproducible)."""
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


def _distinct_best(population: NDArray[np.float64], values: NDArray[np.float64],
                   leaders: NDArray[np.float64], leader_values: NDArray[np.float64],
                   count: int) -> tuple[NDArray[np.float64], NDArray[np.float64]]:
    """``count`` starts: the islands' best ever, fittest first, then distinct others."""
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


def _checked_task(a: ArrayLike, labels: ArrayLike, kind: str, settings: FastConfig
                  ) -> tuple[NDArray[np.float64], NDArray[np.int64]]:
    check_kind(kind)
    label_vector = as_labels(labels)
    sims = np.asarray(a, dtype=np.float64)
    if sims.ndim != 2 or sims.shape[0] != label_vector.size or sims.shape[1] == 0:
        raise OptimizationError(
            f"similarities {sims.shape} do not match {label_vector.size} labels (T x N, N > 0)")
    check_finite(sims, "similarities")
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


def _next_generation(population: NDArray[np.float64], values: NDArray[np.float64],
                     settings: FastConfig, rng: np.random.Generator) -> NDArray[np.float64]:
    """One ``eaSimple`` step on every island (``I x P x N``): selection, ``varAnd``, clip."""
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


FISHER_RIDGE = 1e-3
"""Ridge (relative to the mean within-class variance) of :func:`_fisher_start`."""


def _fisher_start(sims: NDArray[np.float64], label_vector: NDArray[np.int64]
                  ) -> NDArray[np.float64]:
    """E3's extra start: the ridge-regularised Fisher direction, scaled to ``max |w| = 1``."""
    positive = label_vector == 1
    deviations = np.vstack([sims[positive] - sims[positive].mean(axis=0),
                            sims[~positive] - sims[~positive].mean(axis=0)])
    scatter = deviations.T @ deviations / deviations.shape[0]
    ridge = FISHER_RIDGE * max(float(np.trace(scatter)) / scatter.shape[0], 1e-12)
    direction = np.linalg.solve(scatter + ridge * np.eye(scatter.shape[0]),
                                sims[positive].mean(axis=0) - sims[~positive].mean(axis=0))
    largest = np.abs(direction).max()
    return direction / largest if largest > 0.0 else np.ones(sims.shape[1])


def _robust_choice(points: tuple[NDArray[np.float64], ...], sims: NDArray[np.float64],
                   label_vector: NDArray[np.int64], kind: FitnessKind,
                   settings: FastConfig) -> NDArray[np.float64]:
    """The first of ``points`` fittest by :func:`method.fitness`."""
    values = [fitness(sims, label_vector, point, kind, settings.alpha2, settings.alpha3)
              for point in points]
    return points[int(np.argmax(values))]
