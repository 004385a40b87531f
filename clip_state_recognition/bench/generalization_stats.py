"""The generalisation benchmark's statistics: cells, verdict, spreads, the default method."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

REFERENCE = "OPT-2"
"""The paper's method every other one is compared with."""
BASELINES = ("ALL", "ONE", "OPT-1", "OPT-2", "OPT-3", "LINEAR")
CANDIDATES = ("FAST-2", "FISHER", "FISHER-P", "CV")
REQUIRED_GAIN = 3.0
"""Points of mean R_eval over all families a method must gain on OPT-2 ..."""
ALLOWED_DROP = 5.0
"""... while losing at most this many points on any family."""


@dataclass(frozen=True)
class Record:
    """One method on one task."""

    family: str
    seed: int
    method: str
    r_opt: float
    r_eval: float
    seconds: float


def bootstrap_interval(values: np.ndarray, *, resamples: int = 10_000, seed: int = 0
                       ) -> tuple[float, float]:
    """95 % percentile bootstrap interval of the mean of ``values``."""
    rng = np.random.default_rng(seed)
    means = rng.choice(values, size=(resamples, values.size)).mean(axis=1)
    return float(np.percentile(means, 2.5)), float(np.percentile(means, 97.5))


@dataclass(frozen=True)
class Cell:
    """Mean and spread across seeds of one method on one family (percent)."""

    r_opt: float
    r_eval: float
    r_eval_std: float
    gain: float
    gain_low: float
    gain_high: float
    seeds: int
    seconds: float


def summarise(records: Sequence[Record], methods: Sequence[str]
              ) -> tuple[list[str], dict[tuple[str, str], Cell]]:
    """Per family and method: means, seed spread, paired gain on OPT-2 with its interval."""
    families = list(dict.fromkeys(record.family for record in records))
    table: dict[tuple[str, str], Cell] = {}
    for family in families:
        by_method = {name: sorted((r for r in records if r.family == family
                                   and r.method == name), key=lambda r: r.seed)
                     for name in methods}
        reference = np.array([100 * r.r_eval for r in by_method[REFERENCE]])
        for name in methods:
            rows = by_method[name]
            r_eval = np.array([100 * r.r_eval for r in rows])
            gain = r_eval - reference
            low, high = bootstrap_interval(gain)
            std = float(r_eval.std(ddof=1)) if r_eval.size > 1 else 0.0
            table[family, name] = Cell(
                r_opt=float(np.mean([100 * r.r_opt for r in rows])), r_eval=float(r_eval.mean()),
                r_eval_std=std, gain=float(gain.mean()), gain_low=low, gain_high=high,
                seeds=len(rows), seconds=float(np.mean([r.seconds for r in rows])))
    return families, table


def verdict(families: Sequence[str], table: dict[tuple[str, str], Cell], name: str
            ) -> tuple[float, float, str, bool]:
    """Mean gain over families, the worst family gain, that family, and the criterion."""
    gains = np.array([table[family, name].gain for family in families])
    worst = int(np.argmin(gains))
    passed = bool(gains.mean() >= REQUIRED_GAIN and gains.min() >= -ALLOWED_DROP)
    return float(gains.mean()), float(gains[worst]), families[worst], passed


WORST_CASE_MARGIN = 5.0
"""Points of R_eval a default's worst family may lie below the best worst family."""


@dataclass(frozen=True)
class Spread:
    """One method's R_eval (%): mean and worst family mean; p10 and lowest over every run."""

    mean: float
    worst: float
    worst_family: str
    p10: float
    lowest: float


def spreads(records: Sequence[Record], methods: Sequence[str]) -> dict[str, Spread]:
    """The :class:`Spread` of every method over the families and seeds of ``records``."""
    families = list(dict.fromkeys(record.family for record in records))
    result = {}
    for name in methods:
        mine = [record for record in records if record.method == name]
        by_family = {family: float(np.mean([100 * r.r_eval for r in mine
                                            if r.family == family])) for family in families}
        worst_family = min(by_family, key=by_family.__getitem__)
        every = np.array([100 * record.r_eval for record in mine])
        result[name] = Spread(mean=float(np.mean(list(by_family.values()))),
                              worst=by_family[worst_family], worst_family=worst_family,
                              p10=float(np.percentile(every, 10)), lowest=float(every.min()))
    return result


def patrol_passes(patrol: dict[str, dict[str, dict]] | None, name: str) -> bool | None:
    """Whether ``name`` reaches ``patrol_fit.GOAL`` on every lap-2 state (``None``: not run)."""
    if not patrol or name not in patrol:
        return None
    from clip_state_recognition.fixture.patrol_fit import GOAL

    return all(score["accuracy"] >= GOAL for score in patrol[name].values())


def choose_default(spread: dict[str, Spread], candidates: Sequence[str], *,
                   patrol: dict[str, dict[str, dict]] | None = None) -> str | None:
    """The default method: the best mean of those within :data:`WORST_CASE_MARGIN` of the best
    worst family that does not fail the patrol check; ``None`` if none."""
    if not candidates:
        return None
    best_worst = max(spread[name].worst for name in candidates)
    eligible = sorted((name for name in candidates
                       if spread[name].worst >= best_worst - WORST_CASE_MARGIN),
                      key=lambda name: -spread[name].mean)
    for name in eligible:
        if patrol_passes(patrol, name) is not False:
            return name
    return None
