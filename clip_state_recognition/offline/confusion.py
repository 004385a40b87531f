"""Counting right and wrong binary decisions against labels: the one confusion count."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike


@dataclass(frozen=True)
class Confusion:
    """Counts of decisions against labels."""

    true_positives: int = 0
    true_negatives: int = 0
    false_positives: int = 0
    false_negatives: int = 0

    @property
    def total(self) -> int:
        """Counted decisions."""
        return self.correct + self.false_positives + self.false_negatives

    @property
    def correct(self) -> int:
        """Correct decisions."""
        return self.true_positives + self.true_negatives

    @property
    def accuracy(self) -> float | None:
        """``correct / total``, or ``None`` when nothing was counted."""
        return self.correct / self.total if self.total else None


def count_confusion(labels: ArrayLike, decided: ArrayLike) -> Confusion:
    """Count decisions (truthy: true) against as many labels (positive: true)."""
    actual = np.asarray(labels).reshape(-1) > 0
    predicted = np.asarray(decided, dtype=bool).reshape(-1)
    if actual.shape != predicted.shape:
        raise ValueError(f"{actual.size} labels but {predicted.size} decisions")
    return Confusion(true_positives=int(np.count_nonzero(predicted & actual)),
                     true_negatives=int(np.count_nonzero(~predicted & ~actual)),
                     false_positives=int(np.count_nonzero(predicted & ~actual)),
                     false_negatives=int(np.count_nonzero(~predicted & actual)))
