"""Whether a faster image encoder makes the same ``score > threshold`` decisions as torch fp32."""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.usecases.scoring import ScoringBank


@dataclass(frozen=True)
class DecisionDifference:
    """One recognizer that decided one frame differently, with both ``score - threshold``."""

    frame: str
    recognizer: str
    reference_margin: float
    candidate_margin: float


@dataclass(frozen=True)
class DecisionAgreement:
    """How many ``frames`` every recognizer decided alike (``agreeing``), and the differences."""

    frames: int
    agreeing: int
    differences: tuple[DecisionDifference, ...]
    recognizers: tuple[str, ...] = ()

    @property
    def fraction(self) -> float:
        """``agreeing / frames``: frames where all recognizers agree (1 for no frames)."""
        return self.agreeing / self.frames if self.frames else 1.0

    def per_recognizer(self) -> dict[str, float]:
        """Per recognizer, the fraction of frames on which it decided the same."""
        counts = dict.fromkeys(self.recognizers, 0)
        for item in self.differences:
            counts[item.recognizer] = counts.get(item.recognizer, 0) + 1
        return {name: 1.0 - count / self.frames if self.frames else 1.0
                for name, count in counts.items()}

    @property
    def worst_recognizer_fraction(self) -> float:
        """The lowest per-recognizer agreement (1 for no frames or recognizers)."""
        return min(self.per_recognizer().values(), default=1.0)


def compare_decisions(bank: ScoringBank, reference: NDArray[np.float32],
                      candidate: NDArray[np.float32],
                      frame_labels: Sequence[str]) -> DecisionAgreement:
    """Compare ``bank``'s decisions on two encoders' ``(N, D)`` embeddings of the same frames."""
    if len(reference) != len(candidate) or len(reference) != len(frame_labels):
        raise ValueError(f"compare_decisions: {len(reference)} reference and "
                         f"{len(candidate)} candidate embeddings for {len(frame_labels)} "
                         f"frame labels; give one of each per frame")
    thresholds = np.asarray(bank.thresholds, dtype=np.float64)
    reference_margins = np.asarray(bank.evaluate_batch(reference), np.float64) - thresholds
    candidate_margins = np.asarray(bank.evaluate_batch(candidate), np.float64) - thresholds
    differ = (reference_margins > 0) != (candidate_margins > 0)
    differences = tuple(DecisionDifference(frame_labels[row], bank.names[column],
                                           float(reference_margins[row, column]),
                                           float(candidate_margins[row, column]))
                        for row, column in zip(*np.nonzero(differ)))
    return DecisionAgreement(len(reference), int(np.sum(~differ.any(axis=1))), differences,
                             tuple(bank.names))
