"""Whether two image encoders make the same per-frame decisions with the same recognizers.

Used to check a faster backend (``core/encoders/``) against torch fp32: every recognizer of a
bank decides ``score > threshold`` on every frame from each encoder's embeddings; a frame
agrees when every recognizer's decision does. Frames that differ are listed with both
margins (``score - threshold``), which shows how close to the threshold they were.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.usecases.scoring import ScoringBank


@dataclass(frozen=True)
class DecisionDifference:
    """One recognizer that decided one frame differently.

    Attributes:
        frame: The frame's label (bag time, image id).
        recognizer: The recognizer's name.
        reference_margin: ``score - threshold`` with the reference encoder.
        candidate_margin: The same with the candidate encoder.
    """

    frame: str
    recognizer: str
    reference_margin: float
    candidate_margin: float


@dataclass(frozen=True)
class DecisionAgreement:
    """How many frames got identical decisions from every recognizer.

    Attributes:
        frames: Frames compared.
        agreeing: Frames where every recognizer decided the same.
        differences: Every (frame, recognizer) that differed.
        recognizers: The recognizer names compared.
    """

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
    """Compare the decisions of ``bank`` on two encoders' embeddings of the same frames.

    Args:
        bank: The recognizers.
        reference: ``(N, D)`` embeddings from the reference encoder (torch fp32).
        candidate: ``(N, D)`` embeddings of the same frames from the candidate encoder.
        frame_labels: ``N`` labels naming the frames in the differences.

    Raises:
        ValueError: The arrays or labels disagree in length.
    """
    if len(reference) != len(candidate) or len(reference) != len(frame_labels):
        raise ValueError(f"compare_decisions: {len(reference)} reference and "
                         f"{len(candidate)} candidate embeddings for {len(frame_labels)} "
                         f"frame labels; give one of each per frame")
    thresholds = np.asarray(bank.thresholds, dtype=np.float64)
    reference_margins = np.asarray(bank.evaluate_batch(reference), np.float64) - thresholds
    candidate_margins = np.asarray(bank.evaluate_batch(candidate), np.float64) - thresholds
    differ = (reference_margins > 0) != (candidate_margins > 0)
    differences = tuple(
        DecisionDifference(frame_labels[row], bank.names[column],
                           float(reference_margins[row, column]),
                           float(candidate_margins[row, column]))
        for row, column in zip(*np.nonzero(differ)))
    return DecisionAgreement(len(reference), int(np.sum(~differ.any(axis=1))), differences,
                             tuple(bank.names))
