"""Fits that aim at unseen images rather than at the optimisation set ``D_opt``.

``FISHER``, ``FISHER-P``, ``LINEAR`` and ``CV`` (picks one by cross-validation on ``D_opt``);
each gives weights scaled to ``max |w| = 1`` and Algorithm 1's threshold on ``D_opt``.
"""

from __future__ import annotations

import functools
from collections.abc import Callable, Mapping, Sequence
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core import method
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.optimizer.fast import FastConfig, optimize_fast


@dataclass(frozen=True)
class Fitted:
    """Weights in [-1, 1], Algorithm 1's threshold and method-specific details."""

    weights: NDArray[np.float64]
    threshold: float
    details: Mapping[str, Any] = field(default_factory=dict)


FitFunction = Callable[..., Fitted]
"""``function(a, labels, polarity, *, seed) -> Fitted``."""


def _problem(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike
             ) -> tuple[NDArray[np.float64], NDArray[np.int64], NDArray[np.float64]]:
    sims = np.asarray(a, dtype=np.float64)
    label_vector = method.as_labels(labels)
    signs = np.asarray(polarity, dtype=np.float64)
    if sims.ndim != 2 or sims.shape[0] != label_vector.size or sims.shape[1] == 0:
        raise OptimizationError(f"similarities {sims.shape} do not match {label_vector.size} "
                                "labels (T x N, N > 0)")
    if signs.shape != (sims.shape[1],):
        raise OptimizationError(f"polarity must have one value per prompt ({sims.shape[1]}), "
                                f"got shape {signs.shape}")
    if np.all(label_vector == label_vector[0]):
        raise OptimizationError("the optimisation set needs images of both states "
                                "(labels +1 and -1)")
    return sims, label_vector, signs


def finish(a: ArrayLike, labels: ArrayLike, weights: ArrayLike, *,
           fallback: ArrayLike, details: Mapping[str, Any] | None = None) -> Fitted:
    """Scale ``weights`` (all zero or not finite: ``fallback``) to ``max |w| = 1``, fit C_thre."""
    raw = np.asarray(weights, dtype=np.float64)
    if raw.size == 0 or not np.all(np.isfinite(raw)) or not np.any(raw):
        raw = np.asarray(fallback, dtype=np.float64)
    scaled = raw / np.abs(raw).max()
    threshold = method.calc_threshold(method.scores(a, scaled), labels)
    return Fitted(weights=scaled, threshold=threshold, details=dict(details or {}))


def ledoit_wolf_shrinkage(deviations: NDArray[np.float64]) -> float:
    """Ledoit-Wolf shrinkage intensity of ``S = D^T D / T`` towards ``nu I``."""
    count, size = deviations.shape
    scatter = deviations.T @ deviations / count
    target = np.trace(scatter) / size
    distance = float(np.sum((scatter - target * np.eye(size)) ** 2))
    if distance <= 0.0:
        return 1.0
    spread = float(np.sum(np.sum(deviations ** 2, axis=1) ** 2) - count * np.sum(scatter ** 2))
    return float(np.clip(spread / count ** 2 / distance, 0.0, 1.0))


def _shrunk_covariance(features: NDArray[np.float64], label_vector: NDArray[np.int64],
                       shrinkage: float | None = None
                       ) -> tuple[NDArray[np.float64], NDArray[np.float64], float,
                                  NDArray[np.bool_]]:
    """``m_true - m_false``, the shrunk covariance, ``g`` and the true-state mask."""
    positive = label_vector == 1
    mean_true, mean_false = features[positive].mean(axis=0), features[~positive].mean(axis=0)
    deviations = np.vstack([features[positive] - mean_true, features[~positive] - mean_false])
    used = ledoit_wolf_shrinkage(deviations) if shrinkage is None else float(shrinkage)
    if not 0.0 <= used <= 1.0:
        raise OptimizationError(f"shrinkage must be in [0, 1], got {shrinkage}")
    scatter = deviations.T @ deviations / deviations.shape[0]
    size = scatter.shape[0]
    target = max(float(np.trace(scatter)) / size, 1e-18)
    covariance = (1.0 - used) * scatter + used * target * np.eye(size)
    return mean_true - mean_false, covariance, used, positive


def fit_fisher(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike, *, seed: int = 0,
               center: bool = True, shrinkage: float | None = None) -> Fitted:
    """``FISHER``: the discriminant ``((1 - g) S_w + g nu I)^-1 (m_true - m_false)``.

    Args:
        center: Subtract each image's mean similarity first; the weights then sum to zero.
        shrinkage: ``g`` in [0, 1]; ``None``: :func:`ledoit_wolf_shrinkage`.
    """
    sims, label_vector, signs = _problem(a, labels, polarity)
    features = sims - sims.mean(axis=1, keepdims=True) if center else sims
    difference, covariance, used, _ = _shrunk_covariance(features, label_vector, shrinkage)
    direction = np.linalg.lstsq(covariance, difference, rcond=None)[0]
    if center:
        direction = direction - direction.mean()
    return finish(sims, label_vector, direction, fallback=signs,
                  details={"shrinkage": used, "centered": center})


def polarity_prior_difference(difference: NDArray[np.float64],
                              noise_covariance: NDArray[np.float64],
                              pattern: NDArray[np.float64]
                              ) -> tuple[NDArray[np.float64], float, float]:
    """Empirical-Bayes class-mean difference under the prior ``delta ~ N(k q, tau^2 I)``.

    Returns the posterior mean ``k q + tau^2 (tau^2 I + C)^-1 (d - k q)``, ``k`` and ``tau^2``.
    """
    size = difference.size
    if not np.any(pattern):
        return difference, 0.0, float("inf")
    scale = float(pattern @ difference / (pattern @ pattern))
    residual = difference - scale * pattern
    spread = max(0.0, float(residual @ residual - np.trace(noise_covariance))
                 / max(size - 1, 1))
    if spread == 0.0:
        return scale * pattern, scale, 0.0
    posterior = scale * pattern + spread * np.linalg.solve(
        spread * np.eye(size) + noise_covariance, residual)
    return posterior, scale, spread


def fit_fisher_prior(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike, *,
                     seed: int = 0) -> Fitted:
    """``FISHER-P``: :func:`fit_fisher` with the class difference shrunk towards the wording."""
    sims, label_vector, signs = _problem(a, labels, polarity)
    observed, covariance, shrinkage, positive = _shrunk_covariance(
        sims - sims.mean(axis=1, keepdims=True), label_vector)
    noise = covariance * (1.0 / positive.sum() + 1.0 / (~positive).sum())
    difference, scale, spread = polarity_prior_difference(observed, noise, signs - signs.mean())
    direction = np.linalg.lstsq(covariance, difference, rcond=None)[0]
    return finish(sims, label_vector, direction - direction.mean(), fallback=signs,
                  details={"shrinkage": shrinkage, "prior_scale": scale,
                           "prior_spread": spread})


def fit_linear_probe(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike, *, seed: int = 0,
                     inverse_regularisation: float = 1.0, iterations: int = 100) -> Fitted:
    """``LINEAR``: L2 logistic regression (Newton) on per-prompt z-scored similarities.

    ``inverse_regularisation`` is ``C`` of the penalty ``|b|^2 / (2 C)`` (intercept free).
    """
    sims, label_vector, signs = _problem(a, labels, polarity)
    if inverse_regularisation <= 0.0:
        raise OptimizationError("inverse_regularisation must be > 0")
    spread = sims.std(axis=0)
    spread = np.where(spread > 0.0, spread, 1.0)
    design = np.hstack([(sims - sims.mean(axis=0)) / spread, np.ones((sims.shape[0], 1))])
    target = (label_vector == 1).astype(np.float64)
    penalty = np.eye(design.shape[1]) / inverse_regularisation
    penalty[-1, -1] = 0.0
    coefficients = np.zeros(design.shape[1])
    for _ in range(iterations):
        probability = 1.0 / (1.0 + np.exp(-design @ coefficients))
        gradient = design.T @ (probability - target) + penalty @ coefficients
        hessian = (design.T * (probability * (1.0 - probability))) @ design + penalty
        step = np.linalg.lstsq(hessian, gradient, rcond=None)[0]
        coefficients -= step
        if np.max(np.abs(step)) < 1e-10:
            break
    return finish(sims, label_vector, coefficients[:-1] / spread, fallback=signs,
                  details={"inverse_regularisation": inverse_regularisation})


def fold_assignment(labels: NDArray[np.int64], folds: int, rng: np.random.Generator
                    ) -> NDArray[np.intp]:
    """Stratified fold of each image: each state's images shuffled and dealt round-robin."""
    assignment = np.empty(labels.size, dtype=np.intp)
    for state in (1, -1):
        members = rng.permutation(np.flatnonzero(labels == state))
        assignment[members] = np.arange(members.size) % folds
    return assignment


def usable_folds(labels: NDArray[np.int64], requested: int) -> int:
    """Folds for stratified CV: ``requested``, at most the smaller class's size, at least 2."""
    smaller = int(min(np.sum(labels == 1), np.sum(labels == -1)))
    if smaller < 2:
        raise OptimizationError("cross-validation needs at least 2 images of each state")
    return int(max(2, min(requested, smaller)))


FitCallable = Callable[[NDArray[np.float64], NDArray[np.int64], int],
                       tuple[ArrayLike, float]]
"""``fit(a_train, y_train, seed) -> (weights, threshold)``."""


def cross_validated_accuracy(fit: FitCallable, a: ArrayLike, labels: ArrayLike, *, folds: int = 5,
                             repeats: int = 1, seed: int = 0) -> tuple[float, NDArray[np.bool_]]:
    """Accuracy on held-out images of stratified k-fold cross-validation.

    Returns:
        The mean accuracy and, ``repeats x T``, whether each held-out image was right.
    """
    sims = np.asarray(a, dtype=np.float64)
    label_vector = method.as_labels(labels)
    count = usable_folds(label_vector, folds)
    rng = np.random.default_rng(seed)
    correct = np.zeros((repeats, label_vector.size), dtype=bool)
    for repeat in range(repeats):
        assignment = fold_assignment(label_vector, count, rng)
        for fold in range(count):
            held = assignment == fold
            weights, threshold = fit(sims[~held], label_vector[~held],
                                     seed + 7919 * repeat + fold)
            predicted = method.scores(sims[held], weights) > threshold
            correct[repeat, held] = predicted == (label_vector[held] == 1)
    return float(correct.mean()), correct


CV_CANDIDATES: tuple[str, ...] = ("FISHER-P", "FISHER", "ALL", "LINEAR")


def fit_cv_select(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike, *, seed: int = 0,
                  candidates: Sequence[str] = CV_CANDIDATES, folds: int = 5,
                  repeats: int = 2) -> Fitted:
    """``CV``: refit the candidate with the best cross-validated accuracy (ties: the earlier)."""
    sims, label_vector, signs = _problem(a, labels, polarity)
    if "CV" in candidates:
        raise OptimizationError("CV cannot choose among candidates that include CV itself")
    scores_by_name: dict[str, float] = {}
    for name in candidates:
        function = candidate_fit(name)

        def fit(train_a: NDArray[np.float64], train_y: NDArray[np.int64], fit_seed: int,
                function: FitFunction = function) -> tuple[NDArray[np.float64], float]:
            fitted = function(train_a, train_y, signs, seed=fit_seed)
            return fitted.weights, fitted.threshold

        scores_by_name[name] = cross_validated_accuracy(fit, sims, label_vector, folds=folds,
                                                        repeats=repeats, seed=seed)[0]
    best = max(candidates, key=lambda name: (scores_by_name[name], -candidates.index(name)))
    chosen = candidate_fit(best)(sims, label_vector, signs, seed=seed)
    return Fitted(weights=chosen.weights, threshold=chosen.threshold,
                  details={"chosen": best, "cv_accuracy": dict(scores_by_name),
                           **{f"chosen_{key}": value for key, value in chosen.details.items()}})


def fit_fast(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike, *, seed: int = 0,
             kind: method.FitnessKind = "E2", config: FastConfig | None = None) -> Fitted:
    """``FAST-k``: fast mode (:func:`optimize_fast`) with fitness ``kind``."""
    sims, label_vector, signs = _problem(a, labels, polarity)
    result = optimize_fast(sims, label_vector, kind=kind, config=config, seed=seed)
    return finish(sims, label_vector, result.weights, fallback=signs,
                  details={"fitness": result.fitness, "evaluations": result.evaluations})


def _baseline(function: Callable[[ArrayLike, ArrayLike, ArrayLike], tuple[NDArray, float]]
              ) -> FitFunction:
    def fit(a: ArrayLike, labels: ArrayLike, polarity: ArrayLike, *, seed: int = 0) -> Fitted:
        weights, threshold = function(a, labels, polarity)
        return Fitted(weights=np.asarray(weights, dtype=np.float64), threshold=float(threshold))

    return fit


CANDIDATE_FITS: dict[str, FitFunction] = {
    "FISHER": fit_fisher,
    "FISHER-P": fit_fisher_prior,
    "LINEAR": fit_linear_probe,
    "FAST-1": functools.partial(fit_fast, kind="E1"),
    "FAST-2": functools.partial(fit_fast, kind="E2"),
    "FAST-3": functools.partial(fit_fast, kind="E3"),
    "ALL": _baseline(method.fit_all),
    "ONE": _baseline(method.fit_one),
}


def candidate_fit(name: str) -> FitFunction:
    """The fit function of ``name`` (a key of :data:`CANDIDATE_FITS`, or ``CV``)."""
    if name == "CV":
        return fit_cv_select
    try:
        return CANDIDATE_FITS[name]
    except KeyError:
        raise OptimizationError(f"unknown candidate '{name}': use one of "
                                f"{', '.join(CANDIDATE_FITS)} or CV") from None
