"""Registry of the ways to fit a recognizer's weights and threshold (METHOD.md section 7).

Built in: ``OPT-1``, ``OPT-2``, ``OPT-3`` (the paper's GA with fitness E1, E2, E3), ``ALL``
and ``ONE`` (the paper's baselines). Every method is a function taking a :class:`FitRequest`
and returning a :class:`Fit`; :func:`fit_method` validates the problem once, looks the
method up and times it, so a method only has to compute weights and a threshold.

Adding a method: write ``fit_x(request: FitRequest) -> Fit`` (in its
own module, e.g. ``optimizer/fast.py``) and add one ``register_method("X", fit_x, "...")``
line to the built-in section at the end of this file. New per-method options belong in
:class:`FitRequest` as fields with defaults, so existing methods keep working.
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
    """A validated optimisation problem, as handed to a method.

    Attributes:
        a_opt: ``T x N`` similarities of the optimisation set (float64).
        y_opt: Length-T labels, +1/-1, both present.
        polarity: Length-N prompt polarities, +1/-1.
        seed: Seed for stochastic methods.
        progress: Whether the method may show a progress bar on standard error.
        ga_config: GA settings overriding a GA method's defaults (its fitness kind is
            always the method's own), or ``None``.
    """

    a_opt: NDArray[np.float64]
    y_opt: NDArray[np.int64]
    polarity: NDArray[np.int64]
    seed: int = 0
    progress: bool = False
    ga_config: GAConfig | None = None


@dataclass(frozen=True)
class Fit:
    """Weights and threshold fitted by one method.

    Attributes:
        method: Registry name, e.g. ``OPT-2``.
        weights: Length-N weights in ``[-1, 1]``.
        threshold: ``C_thre`` on the optimisation set.
        fitness_kind: ``E1``/``E2``/``E3`` the weights were optimised for, or ``None``.
        seed: Seed used, or ``None`` for a deterministic method.
        seconds: Wall time of the fit.
        details: Method-specific facts (fitness value, generations, evaluations, ...).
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
"""Registered methods by name, in registration order."""

DEFAULT_METHOD = "FISHER"
"""Method used when none is named: the one the generalisation benchmark's worst-case rule
picks (``bench/generalization_stats.choose_default``, ``doc/RESULTS_GENERALIZATION.md``)."""


def register_method(name: str, function: MethodFunction, description: str) -> MethodEntry:
    """Add a method to :data:`METHODS`.

    Args:
        name: Registry name (case-sensitive, no commas, e.g. ``FAST-2``).
        function: ``function(request) -> Fit``.
        description: One line for ``--help`` and reports.

    Raises:
        OptimizationError: if the name is empty, has a comma or is already taken.
    """
    if not name or "," in name or name != name.strip():
        raise OptimizationError(f"method name {name!r} must be non-empty, without commas "
                                "or surrounding spaces")
    if name in METHODS:
        raise OptimizationError(f"method '{name}' is already registered")
    entry = MethodEntry(name=name, function=function, description=description)
    METHODS[name] = entry
    return entry


def get_method(name: str) -> MethodEntry:
    """The entry registered as ``name``.

    Raises:
        OptimizationError: listing the valid names, if ``name`` is unknown.
    """
    try:
        return METHODS[name]
    except KeyError:
        raise OptimizationError(f"unknown method '{name}': use one of "
                                f"{', '.join(METHODS)}") from None


def parse_method_list(text: str) -> tuple[str, ...]:
    """Split ``"OPT-1,OPT-2"`` into checked method names (duplicates dropped, order kept).

    Raises:
        OptimizationError: if a name is unknown or the list is empty.
    """
    names = [part.strip() for part in text.split(",") if part.strip()]
    if not names:
        raise OptimizationError(f"no method named: use one of {', '.join(METHODS)}")
    for name in names:
        get_method(name)
    return tuple(dict.fromkeys(names))


def fit_method(
    name: str,
    a_opt: ArrayLike,
    y_opt: ArrayLike,
    polarity: ArrayLike,
    *,
    seed: int = 0,
    progress: bool = False,
    ga_config: GAConfig | None = None,
) -> Fit:
    """Fit weights and a threshold with the method registered as ``name``.

    Args:
        name: A name from :data:`METHODS`.
        a_opt, y_opt, polarity, seed, progress, ga_config: As the :class:`FitRequest`
            attributes (the seed is recorded in the result).

    Returns:
        The :class:`Fit`, with ``method`` and ``seconds`` filled in here.

    Raises:
        OptimizationError: for an unknown method (listing the valid ones) or a malformed
            problem.
    """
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
    """The paper's GA with fitness ``kind`` as a registry function."""

    def fit_paper_ga(request: FitRequest) -> Fit:
        base_config = request.ga_config if request.ga_config is not None else GAConfig()
        config = replace(base_config, fitness=kind)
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
    """A deterministic baseline of :mod:`clip_state_recognition.core.method` as a registry
    function."""

    def fit_baseline(request: FitRequest) -> Fit:
        weights, threshold = function(request.a_opt, request.y_opt, request.polarity)
        e2 = method.fitness(request.a_opt, request.y_opt, weights, "E2")
        return Fit(method=function.__name__, weights=np.asarray(weights, dtype=np.float64),
                   threshold=float(threshold), fitness_kind=None, seed=None, seconds=0.0,
                   details={"E2": e2})

    return fit_baseline


def _generalizing(name: str, kind: method.FitnessKind | None = None) -> MethodFunction:
    """A method of :mod:`clip_state_recognition.offline.optimizer.generalize` (fast mode, FISHER,
    ...) as a registry function; for fast mode, ``ga_config`` sets population and
    generations."""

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


# Built-in methods. Add new ones here, one register_method line each.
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
