"""The start-up parity check of a backend against torch fp32: with recognizers, each must decide
alike on :data:`DECISION_BAR` of the frames (observed and expected); else the cosine decides."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Protocol

import numpy as np
from numpy.typing import ArrayLike, NDArray

from clip_state_recognition.core.encoders import ImageEncoder
from clip_state_recognition.core.preprocess import PreprocessConfig, preprocess_batch

FP32_MIN_COSINE = 0.9999
REDUCED_MIN_COSINE = 0.995
DECISION_BAR = 0.99
PROBE_FRAMES = 4
MAX_CHECK_FRAMES = 48


class DecisionScorer(Protocol):
    """What the decision check needs of a recognizer bank."""

    @property
    def names(self) -> tuple[str, ...]:
        """Recognizer names in score order."""

    @property
    def thresholds(self) -> NDArray[np.float64]:
        """The ``(R,)`` thresholds."""

    def evaluate_batch(self, embeddings: NDArray[np.float32]) -> NDArray[np.float64]:
        """``(B, R)`` scores of ``(B, D)`` L2-normalised embeddings."""


def probe_frames(count: int = PROBE_FRAMES, *, height: int = 240,
                 width: int = 320) -> list[NDArray[np.uint8]]:
    """Deterministic camera-like RGB frames: gradients, a bright block, edges, noise."""
    frames = []
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    for index in range(count):
        rng = np.random.default_rng(1000 + index)
        phases = rng.uniform(0, 2 * np.pi, 3)
        base = 128 + 80 * np.sin(cols[..., None] / width * (2 + index) + phases
                                 + rows[..., None] / height * np.array([3.0, 1.5, 4.5]))
        top, left = rng.integers(0, height // 2), rng.integers(0, width // 2)
        base[top:top + height // 3, left:left + width // 4] = rng.uniform(0, 255, 3)
        frames.append(np.clip(base + rng.normal(0, 10, base.shape), 0, 255).astype(np.uint8))
    return frames


def normalised(features: ArrayLike) -> NDArray[np.float64]:
    values = np.asarray(features, dtype=np.float64)
    return values / np.maximum(np.linalg.norm(values, axis=-1, keepdims=True), 1e-12)


def row_cosines(reference: ArrayLike, candidate: ArrayLike) -> NDArray[np.float64]:
    """Cosine of each row of ``candidate`` with the same row of ``reference``."""
    return np.sum(normalised(reference) * normalised(candidate), axis=-1)


def expected_agreement(reference_margins: ArrayLike, candidate_margins: ArrayLike
                       ) -> NDArray[np.float64]:
    """Per recognizer, the fraction of (reference margin, observed error) pairs whose sign
    stays, from ``(N, R)`` ``score - threshold`` of torch fp32 and the candidate."""
    reference = np.asarray(reference_margins, dtype=np.float64)
    if reference.shape[0] == 0:
        return np.ones(reference.shape[1], dtype=np.float64)
    errors = np.asarray(candidate_margins, dtype=np.float64) - reference
    moved = reference[:, None, :] + errors[None, :, :]
    flipped = (moved > 0) != (reference[:, None, :] > 0)
    return 1.0 - flipped.mean(axis=(0, 1))


@dataclass(frozen=True)
class DecisionParity:
    """Per recognizer, the fraction of check frames decided alike and the expected one."""

    names: tuple[str, ...]
    observed: tuple[float, ...]
    expected: tuple[float, ...]

    @property
    def worst(self) -> tuple[str, float]:
        """The recognizer that agrees least (on either count) and that agreement."""
        values = [min(pair) for pair in zip(self.observed, self.expected)]
        if not values:
            return "", 1.0
        index = int(np.argmin(values))
        return self.names[index], values[index]


@dataclass(frozen=True)
class ParityResult:
    """How one encoder compared with torch fp32 (``required``: its precision's cosine bar)."""

    min_cosine: float
    required: float
    frames: int = 0
    decisions: DecisionParity | None = None

    @property
    def passed(self) -> bool:
        """Whether the encoder may run."""
        if not np.isfinite(self.min_cosine):
            return False
        if self.decisions is not None:
            return self.decisions.worst[1] >= DECISION_BAR
        return self.min_cosine >= self.required

    def describe(self) -> str:
        """One clause for logs: the measured agreement (or cosine) against its bar."""
        if not np.isfinite(self.min_cosine):
            return "its embeddings are not finite or have the wrong shape"
        if self.decisions is not None:
            name, value = self.decisions.worst
            index = self.decisions.names.index(name)
            observed, expected = (100 * self.decisions.observed[index],
                                  100 * self.decisions.expected[index])
            return (f"'{name}' decides as with torch fp32 on {100 * value:.1f} % of frames "
                    f"(needs {100 * DECISION_BAR:.0f} %: {observed:.1f} % of {self.frames} "
                    f"check frames agreed, {expected:.1f} % expected from their margins; "
                    f"embedding cosine {self.min_cosine:.4f})")
        cosine = f"embedding cosine {self.min_cosine:.6f} vs torch fp32"
        return cosine if self.passed else f"{cosine} is below {self.required}"


@dataclass(frozen=True)
class ParityProbe:
    """Preprocessed check frames, torch fp32's features of them, and recognizers to judge by."""

    pixels: NDArray[np.float32]
    reference: NDArray[np.float32]
    scorer: DecisionScorer | None = None

    def check(self, candidate: ImageEncoder, *, precision: str) -> ParityResult:
        """Run ``candidate`` on the check frames and judge it."""
        features = candidate.encode(self.pixels)
        frames = int(self.pixels.shape[0])
        required = FP32_MIN_COSINE if precision == "fp32" else REDUCED_MIN_COSINE
        if features.shape != self.reference.shape or not np.all(np.isfinite(features)):
            return ParityResult(float("nan"), required, frames)
        cosine = float(np.min(row_cosines(self.reference, features)))
        if self.scorer is None or not self.scorer.names:
            return ParityResult(cosine, required, frames)
        thresholds = np.asarray(self.scorer.thresholds, dtype=np.float64)
        reference_margins = _margins(self.scorer, self.reference, thresholds)
        candidate_margins = _margins(self.scorer, features, thresholds)
        observed = np.mean((reference_margins > 0) == (candidate_margins > 0), axis=0)
        expected = expected_agreement(reference_margins, candidate_margins)
        decisions = DecisionParity(tuple(self.scorer.names), tuple(map(float, observed)),
                                   tuple(map(float, expected)))
        return ParityResult(cosine, required, frames, decisions)


def _margins(scorer: DecisionScorer, features: NDArray[np.float32],
             thresholds: NDArray[np.float64]) -> NDArray[np.float64]:
    scores = scorer.evaluate_batch(normalised(features).astype(np.float32))
    return np.asarray(scores, dtype=np.float64) - thresholds


def check_pixels(config: PreprocessConfig, frames: list[NDArray[np.uint8]] | None = None
                 ) -> NDArray[np.float32]:
    """The probe frames and ``frames`` preprocessed for a model (``(N, 3, H, W)``)."""
    return preprocess_batch(probe_frames() + list(frames or []), config)
