"""Registry of the ways to fit a recognizer's weights and threshold (METHOD.md section 7).

A method is ``fit_x(request: FitRequest) -> Fit``. To add one, add a ``register_method`` line
at the end of this file; new per-method options go into :class:`FitRequest` with defaults.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Mapping
from dataclasses import dataclass, field, replace
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core import method
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.optimizer import generalize
from clip_state_recognition.offline.optimizer.fast import FastConfig
from clip_state_recognition.offline.optimizer.paper import GAConfig, check_problem, optimize_paper


@dataclass(frozen=True)
class FitRequest:
    """A validated optimisation problem for a method (``ga_config``: GA settings, not fitness)."""

    a_opt: NDArray[np.float64]
    y_opt: NDArray[np.int64]
    polarity: NDArray[np.int64]
    seed: int = 0
    progress: bool = False
    ga_config: GAConfig | None = None


@dataclass(frozen=True)
class Fit:
    """Weights (in ``[-1, 1]``) and threshold fitted by one method.

    ``fitness_kind`` (E1/E2/E3) and ``seed`` are ``None`` where the method has none.
    """

    method: str
    weights: NDArray[np.float64]
    threshold: float
    fitness_kind: str | None
    seed: int | None
    seconds: float
    details: Mapping[str, Any] = field(default_factory=dict)


MethodFunction = Callable[[FitRequest], Fit]


@dataclass(frozen=True)
class MethodEntry:
    """One registered method: its name, function and a one-line description."""

    name: str
    function: MethodFunction
    description: str


METHODS: dict[str, MethodEntry] = {}

DEFAULT_METHOD = "FISHER"
"""Method used when none is named (``doc/RESULTS_GENERALIZATION.md``)."""


def register_method(name: str, function: MethodFunction, description: str) -> MethodEntry:
    """Add a method to :data:`METHODS` (``description``: one line for ``--help``)."""
    if not name or "," in name or name != name.strip():
        raise OptimizationError(f"method name {name!r} must be non-empty, without commas "
                                "or surrounding spaces")
    if name in METHODS:
        raise OptimizationError(f"method '{name}' is already registered")
    entry = MethodEntry(name=name, function=function, description=description)
    METHODS[name] = entry
    return entry


def get_method(name: str) -> MethodEntry:
    """The entry registered as ``name``; unknown names raise :class:`OptimizationError`."""
    try:
        return METHODS[name]
    except KeyError:
        raise OptimizationError(f"unknown method '{name}': use one of "
                                f"{', '.join(METHODS)}") from None


def parse_method_list(text: str) -> tuple[str, ...]:
    """Split ``"OPT-1,OPT-2"`` into checked method names (duplicates dropped, order kept)."""
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise OptimizationError(f"no method named: use one of {', '.join(METHODS)}")
    for name in names:
        get_method(name)
    return tuple(dict.fromkeys(names))


def fit_method(name: str, a_opt: ArrayLike, y_opt: ArrayLike, polarity: ArrayLike, *,
               seed: int = 0, progress: bool = False, ga_config: GAConfig | None = None) -> Fit:
    """Fit weights and a threshold with the method registered as ``name``."""
    entry = get_method(name)
    sims, labels = check_problem(a_opt, y_opt)
    polarity_vector = np.asarray(polarity)
    if polarity_vector.shape != (sims.shape[1],) or not np.all(np.isin(polarity_vector,
                                                                        (1, -1))):
        raise OptimizationError(f"polarity must be {sims.shape[1]} values of +1/-1, one per "
                                f"prompt, got shape {polarity_vector.shape}")
    request = FitRequest(a_opt=sims, y_opt=labels, polarity=polarity_vector.astype(np.int64),
                         seed=int(seed), progress=progress, ga_config=ga_config)
    started = time.perf_counter()
    fit = entry.function(request)
    return replace(fit, method=name, seconds=time.perf_counter() - started)


def _paper_ga(kind: method.FitnessKind) -> MethodFunction:
    def fit_paper_ga(request: FitRequest) -> Fit:
        config = replace(request.ga_config or GAConfig(), fitness=kind)
        result = optimize_paper(request.a_opt, request.y_opt, config=config,
                                seed=request.seed, progress=request.progress)
        return Fit(method=f"GA-{kind}", weights=result.weights, threshold=result.threshold,
                   fitness_kind=kind, seed=request.seed, seconds=result.seconds,
                   details={"fitness": result.fitness, "generations": result.generations,
                            "population": config.population,
                            "evaluations": result.evaluations})

    return fit_paper_ga


def _baseline(function: Callable[[ArrayLike, ArrayLike, ArrayLike],
                                 tuple[NDArray, float]]) -> MethodFunction:
    def fit_baseline(request: FitRequest) -> Fit:
        weights, threshold = function(request.a_opt, request.y_opt, request.polarity)
        e2 = method.fitness(request.a_opt, request.y_opt, weights, "E2")
        return Fit(method=function.__name__, weights=np.asarray(weights, dtype=np.float64),
                   threshold=float(threshold), fitness_kind=None, seed=None, seconds=0.0,
                   details={"E2": e2})

    return fit_baseline


def _generalizing(name: str, kind: method.FitnessKind | None = None) -> MethodFunction:
    """A :mod:`.generalize` method; for fast mode ``ga_config`` sets population, generations."""

    def fit_generalizing(request: FitRequest) -> Fit:
        if kind is not None and request.ga_config is not None:
            config = FastConfig(population=request.ga_config.population,
                                generations=request.ga_config.generations)
            fitted = generalize.fit_fast(request.a_opt, request.y_opt, request.polarity,
                                         seed=request.seed, kind=kind, config=config)
        else:
            fitted = generalize.candidate_fit(name)(request.a_opt, request.y_opt,
                                                    request.polarity, seed=request.seed)
        return Fit(method=name, weights=fitted.weights, threshold=fitted.threshold,
                   fitness_kind=kind, seed=request.seed, seconds=0.0,
                   details=dict(fitted.details))

    return fit_generalizing


register_method("OPT-1", _paper_ga("E1"), "paper GA (DEAP, 300x300), fitness E1 (correct count)")
register_method("OPT-2", _paper_ga("E2"), "paper GA (DEAP, 300x300), fitness E2 (+ margin sum)")
register_method("OPT-3", _paper_ga("E3"), "paper GA (DEAP, 300x300), fitness E3 (+ margin/"
                "spread)")
register_method("ALL", _baseline(method.fit_all), "every prompt, weight = its polarity")
register_method("ONE", _baseline(method.fit_one), "the single prompt with the best E2")
register_method("FAST-1", _generalizing("FAST-1", "E1"), "fast mode (vectorised GA + local "
                "search), fitness E1; as fit as OPT-1 in a fraction of the time")
register_method("FAST-2", _generalizing("FAST-2", "E2"), "fast mode, fitness E2 (exact LP step); "
                "as fit as OPT-2 in a fraction of the time")
register_method("FAST-3", _generalizing("FAST-3", "E3"), "fast mode, fitness E3")
register_method("FISHER", _generalizing("FISHER"), "shrinkage Fisher discriminant on "
                "per-image-centred similarities (best on unseen images, "
                "doc/RESULTS_GENERALIZATION.md)")
register_method("FISHER-P", _generalizing("FISHER-P"), "FISHER with the class difference "
                "shrunk towards the prompts' wording (as good on unseen images)")
register_method("CV", _generalizing("CV"), "picks FISHER-P, FISHER, ALL or LINEAR by 5-fold "
                "cross-validation on the optimisation set")
