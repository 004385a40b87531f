"""Fit recognizers on a similarity set, with trust report and provenance, or their placeholder."""

from __future__ import annotations

import datetime
import os
import re
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.recognizer_file import Provenance, Recognizer, save_recognizer
from clip_state_recognition.core.recognizer_schema import slug
from clip_state_recognition.errors import OptimizationError
from clip_state_recognition.offline.optimizer.methods import DEFAULT_METHOD, METHODS, fit_method
from clip_state_recognition.offline.optimizer.paper import GAConfig
from clip_state_recognition.offline.optimizer.trust import TrustReport, assess, summary_lines
from clip_state_recognition.offline.report import MethodResult, write_report_files
from clip_state_recognition.offline.similarity_file import SimilaritySet
from clip_state_recognition.offline.staged_output import staged_directory

DEFAULT_CV_REPEATS = 3


@dataclass(frozen=True)
class FittedRecognizer:
    """One method's outcome: its fit and scores, and its recognizer with provenance."""

    result: MethodResult
    recognizer: Recognizer
    is_default: bool


@dataclass(frozen=True)
class FittingOutcome:
    """One entry per method, in the order asked for, and the default method's trust report."""

    fitted: tuple[FittedRecognizer, ...]
    default_method: str
    trust: TrustReport

    @property
    def default(self) -> FittedRecognizer:
        """The default method's entry."""
        return next(item for item in self.fitted if item.is_default)

    @property
    def results(self) -> tuple[MethodResult, ...]:
        """Every method's result, in order (for the report)."""
        return tuple(item.result for item in self.fitted)


def recognizer_name(task: str, method_name: str, *, default: bool) -> str:
    """``<task>`` for the default method's recognizer, else ``<task>_<method>``."""
    return slug(task) if default else slug(f"{task}_{method_name}")


def trust_note(trust: TrustReport | None) -> str:
    """``"; cross-validated accuracy 90 % (95 % 70-97 %)"`` for the recognizer's notes."""
    if trust is None or trust.cv_accuracy is None or trust.cv_low is None \
            or trust.cv_high is None:
        return ""
    return (f"; cross-validated accuracy {100 * trust.cv_accuracy:.0f} % (95 % "
            f"{100 * trust.cv_low:.0f}-{100 * trust.cv_high:.0f} %) on held-out optimisation "
            "images")


def assess_fit(result: MethodResult, sims: SimilaritySet, *, ga_config: GAConfig | None,
               cv_repeats: int, seed: int) -> TrustReport:
    """How far to trust one method's recognizer: cross-validated accuracy, margin, warnings."""
    name = result.fit.method

    def refit(a: NDArray[np.float64], labels: NDArray[np.int64], fold_seed: int
              ) -> tuple[NDArray[np.float64], float]:
        fit = fit_method(name, a, labels, sims.polarity, seed=fold_seed, ga_config=ga_config)
        return fit.weights, fit.threshold

    return assess(sims.a_opt, sims.y_opt, result.fit.weights, result.fit.threshold,
                  method_name=name, fit=refit if cv_repeats > 0 else None,
                  repeats=max(cv_repeats, 1), seed=seed)


def fitted_recognizer(result: MethodResult, sims: SimilaritySet, *, model: ModelRef,
                      name: str, description: str, date: str, notes: str,
                      trust: TrustReport | None = None) -> Recognizer:
    """The recognizer of one fit on ``sims``, with its provenance (and ``trust``'s accuracy)."""
    fit = result.fit
    fitness_value = fit.details.get("fitness")
    provenance = Provenance(
        method=fit.method, fitness=fit.fitness_kind, seed=fit.seed, r_opt=result.opt.accuracy,
        r_eval=None if result.eval is None else result.eval.accuracy, n_opt=int(sims.y_opt.size),
        n_eval=None if sims.y_eval is None else int(sims.y_eval.size), date=date, fitted=True,
        fitness_value=float(fitness_value) if isinstance(fitness_value, (int, float)) else None,
        margin=float(np.mean(result.opt.labels * result.opt.margins)),
        cv_accuracy=None if trust is None else trust.cv_accuracy,
        notes=notes + trust_note(trust))
    return Recognizer.from_arrays(
        name=name, texts=sims.prompts, polarity=sims.polarity, weights=fit.weights,
        threshold=fit.threshold, model=model, provenance=provenance, description=description)


def fit_recognizers(sims: SimilaritySet, *, methods: Sequence[str], model: ModelRef, seed: int = 0,
                    ga_config: GAConfig | None = None, cv_repeats: int = DEFAULT_CV_REPEATS,
                    default_method: str | None = None, date: str | None = None,
                    source: str = "a similarity set", default_name: str | None = None,
                    default_description: str | None = None, default_notes: str | None = None,
                    progress: bool = False) -> FittingOutcome:
    """Fit one recognizer per method on ``sims``'s optimisation set and assess the default
    (``default_method``: the registry's default if asked for, else the first) with
    ``cv_repeats`` cross-validations (``0``: none); ``date`` defaults to now, UTC."""
    methods = list(methods)
    if not methods:
        raise OptimizationError("no method to fit; name at least one (e.g. --methods OPT-2)")
    chosen = default_method or (DEFAULT_METHOD if DEFAULT_METHOD in methods else methods[0])
    if chosen not in methods:
        raise OptimizationError(f"the default method {chosen} is not among {', '.join(methods)}")
    results = [MethodResult.from_fit(fit_method(name, sims.a_opt, sims.y_opt, sims.polarity,
                                                seed=seed, progress=progress,
                                                ga_config=ga_config), sims)
               for name in methods]
    default_result = results[methods.index(chosen)]
    trust = assess_fit(default_result, sims, ga_config=ga_config, cv_repeats=cv_repeats, seed=seed)
    stamp = date or datetime.datetime.now(datetime.UTC).isoformat(timespec="seconds")
    fitted = []
    for result in results:
        is_default = result is default_result
        method_name = result.fit.method
        name = recognizer_name(sims.task, method_name, default=is_default)
        description = f"{sims.task}, fitted with {method_name}"
        notes = f"{source}: {METHODS[method_name].description}"
        if is_default:
            name, description, notes = (default_name or name, default_description or description,
                                        default_notes or notes)
        recognizer = fitted_recognizer(result, sims, model=model, name=name,
                                       description=description, date=stamp, notes=notes,
                                       trust=trust if is_default else None)
        fitted.append(FittedRecognizer(result, recognizer, is_default))
    return FittingOutcome(tuple(fitted), chosen, trust)


def unfitted_recognizer(*, name: str, description: str, texts: Sequence[str],
                        polarity: ArrayLike, threshold: float, model: ModelRef, notes: str,
                        date: str | None = None) -> Recognizer:
    """The ALL-weights placeholder of a prompt set (``clip-state prompts --out``)."""
    provenance = Provenance(method="ALL", date=date or datetime.date.today().isoformat(),
                            fitted=False, notes=notes)
    return Recognizer.from_arrays(name=name, description=description, texts=list(texts),
                                  polarity=polarity, weights=np.asarray(polarity).astype(float),
                                  threshold=threshold, model=model, provenance=provenance)


def recognizer_file_name(task: str, method_name: str, *, default: bool) -> str:
    """``<task>.yaml`` for the default method, else ``methods/<task>_<METHOD>.yaml``."""
    if default:
        return f"{slug(task)}.yaml"
    return f"methods/{slug(task)}_{re.sub(r'[^A-Za-z0-9._-]+', '_', method_name)}.yaml"


def save_fitting(outcome: FittingOutcome, sims: SimilaritySet, *, model: ModelRef,
                 out_dir: str | os.PathLike[str]) -> list[str]:
    """Write ``clip-state optimize``'s output all at once; the recognizer files, relative."""
    files = [recognizer_file_name(sims.task, item.result.fit.method, default=item.is_default)
             for item in outcome.fitted]
    if len(set(files)) != len(files):
        names = ", ".join(item.result.fit.method for item in outcome.fitted)
        raise OptimizationError(f"methods {names} give clashing file names")
    with staged_directory(out_dir) as staging:
        for item, file_name in zip(outcome.fitted, files):
            (staging / file_name).parent.mkdir(parents=True, exist_ok=True)
            save_recognizer(item.recognizer, staging / file_name)
        write_report_files(staging, task=sims.task, default=outcome.default_method,
                           results=outcome.results, prompts=sims.prompts, model=model.describe(),
                           trust=outcome.trust.as_dict(), trust_lines=summary_lines(outcome.trust))
    return files
