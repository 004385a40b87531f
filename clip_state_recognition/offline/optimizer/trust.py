"""How far to trust a fitted recognizer: cross-validated accuracy, class margin, warnings."""

from __future__ import annotations

import math
from dataclasses import dataclass, replace

import numpy as np
from numpy.typing import ArrayLike

from clip_state_recognition.core import method
from clip_state_recognition.offline.optimizer.generalize import (FitCallable,
                                                                 cross_validated_accuracy,
                                                                 usable_folds)

MIN_PER_STATE = 8
"""Fewer images of a state than this trigger the "too few" warning (the paper uses 10)."""
MIN_MINORITY_SHARE = 0.3
"""A state with a smaller share of the images than this triggers the "unbalanced" warning."""
HAIR_RELATIVE_GAP = 0.25
"""A class gap below this many within-class standard deviations is "by a hair"."""
OVERFIT_POINTS = 0.15
"""Cross-validated accuracy this far below R_opt triggers the over-fitting warning."""
LOW_ACCURACY = 0.75
"""Cross-validated accuracy below this triggers the "unreliable" warning."""


@dataclass(frozen=True)
class TrustReport:
    """What the optimisation data say about a recognizer (accuracies as fractions).

    Attributes:
        cv_accuracy: Cross-validated accuracy (``None``: not computed or a state has fewer
            than 2 images), with its 95 % Wilson interval ``cv_low``-``cv_high``.
        cv_folds: Folds used (0 if not computed).
        margin: Signed distance, in score units, of the image closest to the threshold.
        gap: Lowest "true" score minus highest "false" score (negative: overlap).
        relative_gap: ``gap`` over the pooled within-class standard deviation of the scores.
    """

    method: str
    n_true: int
    n_false: int
    r_opt: float
    cv_accuracy: float | None
    cv_low: float | None
    cv_high: float | None
    cv_folds: int
    cv_repeats: int
    margin: float
    gap: float
    relative_gap: float
    warnings: tuple[str, ...]

    def as_dict(self) -> dict:
        """Strict-JSON values for ``report.json``: accuracies in percent, ``None`` if undefined."""

        def percent(value: float | None) -> float | None:
            return None if value is None else 100.0 * value

        def finite(value: float) -> float | None:
            return value if math.isfinite(value) else None

        return {"method": self.method, "n_true": self.n_true, "n_false": self.n_false,
                "R_opt": percent(self.r_opt), "R_cv": percent(self.cv_accuracy),
                "R_cv_low": percent(self.cv_low), "R_cv_high": percent(self.cv_high),
                "cv_folds": self.cv_folds, "cv_repeats": self.cv_repeats,
                "margin": finite(self.margin), "gap": finite(self.gap),
                "relative_gap": finite(self.relative_gap), "warnings": list(self.warnings)}


def wilson_interval(successes: float, trials: int, *, z: float = 1.96) -> tuple[float, float]:
    """Wilson score interval of a proportion (``successes`` may be a mean over repeats)."""
    if trials <= 0:
        return 0.0, 1.0
    share = successes / trials
    denominator = 1.0 + z * z / trials
    centre = (share + z * z / (2 * trials)) / denominator
    half = z * math.sqrt(share * (1 - share) / trials + z * z / (4 * trials * trials)) \
        / denominator
    return max(0.0, centre - half), min(1.0, centre + half)


def class_margin(e: ArrayLike, labels: ArrayLike, threshold: float
                 ) -> tuple[float, float, float]:
    """``(margin, gap, relative_gap)`` of scores ``e`` (see :class:`TrustReport`)."""
    scores = np.asarray(e, dtype=np.float64)
    label_vector = method.as_labels(labels)
    positive = label_vector == 1
    margin = float(np.min(label_vector * (scores - threshold)))
    if not positive.any() or positive.all():
        return margin, float("nan"), float("nan")
    gap = float(scores[positive].min() - scores[~positive].max())
    pooled = math.sqrt((np.var(scores[positive]) * positive.sum()
                        + np.var(scores[~positive]) * (~positive).sum()) / scores.size)
    relative = gap / pooled if pooled > 0.0 else (math.inf if gap > 0 else -math.inf)
    return margin, gap, float(relative)


def assess(a: ArrayLike, labels: ArrayLike, weights: ArrayLike, threshold: float, *,
           method_name: str, fit: FitCallable | None, folds: int = 5, repeats: int = 3,
           seed: int = 0) -> TrustReport:
    """Assess a recognizer fitted on the optimisation set ``a``/``labels``.

    Args:
        fit: The method, refitted on each training fold; ``None`` skips cross-validation.
    """
    sims = np.asarray(a, dtype=np.float64)
    label_vector = method.as_labels(labels)
    e = method.scores(sims, weights)
    r_opt = method.accuracy(e, label_vector, threshold)
    margin, gap, relative_gap = class_margin(e, label_vector, threshold)
    n_true, n_false = int(np.sum(label_vector == 1)), int(np.sum(label_vector == -1))
    cv_accuracy = cv_low = cv_high = None
    used_folds = 0
    if fit is not None and min(n_true, n_false) >= 2:
        used_folds = usable_folds(label_vector, folds)
        cv_accuracy, _ = cross_validated_accuracy(fit, sims, label_vector, folds=folds,
                                                  repeats=repeats, seed=seed)
        cv_low, cv_high = wilson_interval(cv_accuracy * label_vector.size, label_vector.size)
    report = TrustReport(method=method_name, n_true=n_true, n_false=n_false, r_opt=r_opt,
                         cv_accuracy=cv_accuracy, cv_low=cv_low, cv_high=cv_high,
                         cv_folds=used_folds, cv_repeats=repeats if used_folds else 0,
                         margin=margin, gap=gap, relative_gap=relative_gap, warnings=())
    return replace(report, warnings=tuple(trust_warnings(report)))


def trust_warnings(report: TrustReport) -> list[str]:
    """The warnings that apply to ``report`` (plain language, one line each)."""
    warnings = []
    fewest = min(report.n_true, report.n_false)
    if fewest < MIN_PER_STATE:
        state = "true" if report.n_true < report.n_false else "false"
        warnings.append(f"too few images: only {fewest} of state {state}; label at least 10 "
                        "per state before trusting this recognizer or its estimate")
    total = report.n_true + report.n_false
    if fewest / total < MIN_MINORITY_SHARE:
        warnings.append(f"unbalanced: {report.n_true} true vs {report.n_false} false images; "
                        "the threshold leans towards the larger state, add images of the "
                        "smaller one")
    if report.margin <= 0.0 or not report.gap > 0.0:
        wrong = round((1.0 - report.r_opt) * total)
        warnings.append(f"not separable: the classes overlap on the optimisation images "
                        f"({wrong} of {total} on the wrong side of the threshold)")
    elif report.relative_gap < HAIR_RELATIVE_GAP:
        warnings.append(f"separable only by a hair: the gap between the classes is "
                        f"{report.relative_gap:.2f} within-class standard deviations "
                        f"({report.gap:.2g} in score units); small changes in lighting or "
                        "viewpoint will flip decisions")
    if (report.cv_accuracy is not None and report.cv_low is not None
            and report.cv_high is not None):
        if report.cv_accuracy < report.r_opt - OVERFIT_POINTS:
            warnings.append(f"over-fitted: {100 * report.r_opt:.0f} % on the optimisation "
                            f"images but about {100 * report.cv_accuracy:.0f} % on held-out "
                            "ones; expect the lower figure on new images")
        if report.cv_accuracy < LOW_ACCURACY:
            warnings.append(f"unreliable: cross-validated accuracy "
                            f"{100 * report.cv_accuracy:.0f} % (95 % interval "
                            f"{100 * report.cv_low:.0f}-{100 * report.cv_high:.0f} %); try "
                            "other prompts or more images")
    elif fewest < 2:
        warnings.append("no cross-validated estimate: a state has fewer than 2 images")
    return warnings


def summary_lines(report: TrustReport) -> list[str]:
    """A few lines for the terminal and ``report.md``."""
    lines = [f"{report.method}: R_opt {100 * report.r_opt:.0f} % on {report.n_true} true + "
             f"{report.n_false} false images"]
    if (report.cv_accuracy is not None and report.cv_low is not None
            and report.cv_high is not None):
        lines.append(f"  unseen-image accuracy (cross-validated, {report.cv_folds}-fold x "
                     f"{report.cv_repeats}): {100 * report.cv_accuracy:.0f} % (95 % interval "
                     f"{100 * report.cv_low:.0f}-{100 * report.cv_high:.0f} %)")
    lines.append(f"  class margin: closest image {report.margin:+.3g} from the threshold; gap "
                 f"{report.gap:+.3g} = {report.relative_gap:+.2f} within-class std")
    lines += [f"  warning: {warning}" for warning in report.warnings]
    return lines
