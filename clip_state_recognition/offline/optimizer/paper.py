"""The paper's optimiser ("paper mode"): the DEAP genetic algorithm of METHOD.md section 6.

DEAP draws from Python's global :mod:`random`: :func:`optimize_paper` seeds it for the run and
restores it afterwards, so a seed always gives the same weights (runs are not thread-safe).
"""

from __future__ import annotations

import functools
import random
import sys
import time
from collections.abc import Callable
from dataclasses import dataclass

import numpy as np
from deap import algorithms, base, creator, tools
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core import method
from clip_state_recognition.errors import OptimizationError

FITNESS_CLASS = "ClipStateFitnessMax"
INDIVIDUAL_CLASS = "ClipStateIndividual"
WEIGHT_LOW = -1.0
WEIGHT_HIGH = 1.0


@dataclass(frozen=True)
class GAConfig:
    """Settings of the genetic algorithm (``eaSimple``'s and its operators'); the paper's.

    ``mutation_indpb`` is the chance of mutating each weight of a mutated individual;
    ``fitness`` is METHOD.md section 5's E1/E2/E3, ``alpha2``/``alpha3`` weigh their terms.
    """

    population: int = 300
    generations: int = 300
    cxpb: float = 0.5
    blend_alpha: float = 0.5
    mutpb: float = 0.2
    mutation_mu: float = 0.0
    mutation_sigma: float = 0.5
    mutation_indpb: float = 0.2
    tournament_size: int = 3
    fitness: method.FitnessKind = "E2"
    alpha2: float = 1.0
    alpha3: float = 1e-5

    def __post_init__(self) -> None:
        for name in ("population", "generations", "tournament_size"):
            value = getattr(self, name)
            if isinstance(value, bool) or not isinstance(value, int) or value < 1:
                raise OptimizationError(f"GA setting '{name}' must be an integer >= 1, "
                                        f"got {value!r}")
        if self.population < 2:
            raise OptimizationError(
                f"GA setting 'population' must be at least 2 to mate, got {self.population}")
        for name in ("cxpb", "mutpb", "mutation_indpb"):
            value = getattr(self, name)
            if not 0.0 <= value <= 1.0:
                raise OptimizationError(f"GA setting '{name}' is a probability in [0, 1], "
                                        f"got {value!r}")
        if self.mutation_sigma < 0.0 or self.blend_alpha < 0.0:
            raise OptimizationError("GA settings 'mutation_sigma' and 'blend_alpha' must be "
                                    ">= 0")
        if self.fitness not in method.FITNESS_KINDS:
            raise OptimizationError(f"GA setting 'fitness' must be one of "
                                    f"{method.FITNESS_KINDS}, got {self.fitness!r}")


@dataclass(frozen=True)
class GAResult:
    """Outcome of one GA run: best weights, their threshold and fitness, and its cost."""

    weights: NDArray[np.float64]
    threshold: float
    fitness: float
    seconds: float
    generations: int
    evaluations: int


def _clipped(operator: Callable[..., tuple[list[float], ...]]
             ) -> Callable[..., tuple[list[float], ...]]:
    """Clip every individual a variation operator returns to ``[-1, 1]``."""

    @functools.wraps(operator)
    def wrapper(*args: object, **kwargs: object) -> tuple[list[float], ...]:
        children = operator(*args, **kwargs)
        for child in children:
            child[:] = [min(WEIGHT_HIGH, max(WEIGHT_LOW, value)) for value in child]
        return children

    return wrapper


def build_toolbox(config: GAConfig, *, n_prompts: int,
                  evaluate: Callable[[list[float]], tuple[float]]) -> base.Toolbox:
    """METHOD.md section 6's DEAP toolbox; ``mate`` and ``mutate`` clip to ``[-1, 1]``."""
    if not hasattr(creator, FITNESS_CLASS):  # once per process: DEAP warns on re-creation
        creator.create(FITNESS_CLASS, base.Fitness, weights=(1.0,))
    if not hasattr(creator, INDIVIDUAL_CLASS):
        creator.create(INDIVIDUAL_CLASS, list, fitness=getattr(creator, FITNESS_CLASS))
    toolbox = base.Toolbox()
    toolbox.register("weight", random.uniform, WEIGHT_LOW, WEIGHT_HIGH)
    toolbox.register("individual", tools.initRepeat, getattr(creator, INDIVIDUAL_CLASS),
                     toolbox.weight, n_prompts)
    toolbox.register("population", tools.initRepeat, list, toolbox.individual)
    toolbox.register("evaluate", evaluate)
    toolbox.register("mate", tools.cxBlend, alpha=config.blend_alpha)
    toolbox.register("mutate", tools.mutGaussian, mu=config.mutation_mu,
                     sigma=config.mutation_sigma, indpb=config.mutation_indpb)
    toolbox.register("select", tools.selTournament, tournsize=config.tournament_size)
    toolbox.decorate("mate", _clipped)
    toolbox.decorate("mutate", _clipped)
    return toolbox


def check_problem(a: ArrayLike, labels: ArrayLike) -> tuple[NDArray[np.float64],
                                                             NDArray[np.int64]]:
    """Check ``T x N`` finite similarities and +1/-1 labels of both classes, one per row."""
    sims = np.asarray(a, dtype=np.float64)
    if sims.ndim != 2 or sims.shape[0] == 0 or sims.shape[1] == 0:
        raise OptimizationError(
            f"similarities must be a non-empty T x N matrix, got shape {sims.shape}")
    method.check_finite(sims, "similarities")
    label_vector = method.as_labels(labels)
    if label_vector.shape[0] != sims.shape[0]:
        raise OptimizationError(f"{sims.shape[0]} rows of similarities but "
                                f"{label_vector.shape[0]} labels")
    if np.all(label_vector == 1) or np.all(label_vector == -1):
        raise OptimizationError("the optimisation set needs images of both states "
                                "(labels +1 and -1)")
    return sims, label_vector


def optimize_paper(a: ArrayLike, labels: ArrayLike, *, config: GAConfig | None = None,
                   seed: int = 0, progress: bool = False) -> GAResult:
    """Optimise prompt weights with the paper's GA (``config`` ``None``: the paper's, E2)."""
    settings = config if config is not None else GAConfig()
    sims, label_vector = check_problem(a, labels)
    counter = [0]

    def evaluate(individual: list[float]) -> tuple[float]:
        counter[0] += 1
        return (method.fitness(sims, label_vector, individual, settings.fitness,
                               alpha2=settings.alpha2, alpha3=settings.alpha3),)

    toolbox = build_toolbox(settings, n_prompts=sims.shape[1], evaluate=evaluate)
    saved_state = random.getstate()
    started = time.perf_counter()
    try:
        random.seed(seed)
        population = toolbox.population(n=settings.population)
        hall_of_fame = tools.HallOfFame(1)
        bar = None
        if progress:
            from tqdm import tqdm

            bar = tqdm(total=settings.generations, desc="GA generations", unit="gen",
                       file=sys.stderr, leave=False, dynamic_ncols=True)
        try:
            # eaSimple one generation at a time: identical to one call with ngen=G (every
            # individual is evaluated after each call), and lets a progress bar advance.
            population, _ = algorithms.eaSimple(population, toolbox, cxpb=settings.cxpb,
                                                mutpb=settings.mutpb, ngen=0,
                                                halloffame=hall_of_fame, verbose=False)
            for _ in range(settings.generations):
                population, _ = algorithms.eaSimple(population, toolbox, cxpb=settings.cxpb,
                                                    mutpb=settings.mutpb, ngen=1,
                                                    halloffame=hall_of_fame, verbose=False)
                if bar is not None:
                    bar.update(1)
                    bar.set_postfix(best=f"{hall_of_fame[0].fitness.values[0]:.4g}")
        finally:
            if bar is not None:
                bar.close()
    finally:
        random.setstate(saved_state)
    best = hall_of_fame[0]
    weights = np.clip(np.asarray(best, dtype=np.float64), WEIGHT_LOW, WEIGHT_HIGH)
    if not np.any(weights):
        raise OptimizationError("the GA found no usable weights (all zero)")
    threshold = method.calc_threshold(method.scores(sims, weights), label_vector)
    return GAResult(weights=weights, threshold=threshold, fitness=float(best.fitness.values[0]),
                    seconds=time.perf_counter() - started, generations=settings.generations,
                    evaluations=counter[0])
