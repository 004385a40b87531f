"""The start-up parity check: a backend's embeddings against torch fp32's.

A few deterministic probe frames (smooth colour gradients, edges and noise, like a camera's)
are preprocessed once; the candidate encoder's L2-normalised embeddings must reach a cosine
of at least :data:`FP32_MIN_COSINE` (fp32 backends) or :data:`REDUCED_MIN_COSINE` (bf16,
int8) with torch fp32's on every probe frame.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from clip_state_recognition.core.encoders import ImageEncoder
from clip_state_recognition.core.preprocess import PreprocessConfig, preprocess_batch

FP32_MIN_COSINE = 0.9999
REDUCED_MIN_COSINE = 0.995
PROBE_FRAMES = 4


def min_cosine_for(precision: str) -> float:
    """The parity bar of a precision (fp32: 0.9999; bf16, fp16, int8: 0.995)."""
    return FP32_MIN_COSINE if precision == "fp32" else REDUCED_MIN_COSINE


def probe_frames(count: int = PROBE_FRAMES, *, height: int = 240,
                 width: int = 320) -> list[np.ndarray]:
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


def normalised(features: np.ndarray) -> np.ndarray:
    """Rows scaled to unit length (``float64``)."""
    values = np.asarray(features, dtype=np.float64)
    return values / np.maximum(np.linalg.norm(values, axis=-1, keepdims=True), 1e-12)


def row_cosines(reference: np.ndarray, candidate: np.ndarray) -> np.ndarray:
    """Cosine of each row of ``candidate`` with the same row of ``reference``."""
    return np.sum(normalised(reference) * normalised(candidate), axis=-1)


@dataclass(frozen=True)
class ParityResult:
    """How one encoder compared with torch fp32 on the probe frames.

    Attributes:
        min_cosine: The lowest per-frame embedding cosine.
        required: The bar for the encoder's precision.
    """

    min_cosine: float
    required: float

    @property
    def passed(self) -> bool:
        """Whether every probe frame reached the bar."""
        return self.min_cosine >= self.required


def probe_pixels(config: PreprocessConfig) -> np.ndarray:
    """The probe frames preprocessed for a model (``(PROBE_FRAMES, 3, H, W)`` float32)."""
    return preprocess_batch(probe_frames(), config)


def check_parity(candidate: ImageEncoder, reference_features: np.ndarray, pixels: np.ndarray,
                 *, precision: str) -> ParityResult:
    """Run ``candidate`` on ``pixels`` and compare with torch fp32's ``reference_features``."""
    features = candidate.encode(pixels)
    if features.shape != reference_features.shape or not np.all(np.isfinite(features)):
        return ParityResult(float("nan"), min_cosine_for(precision))
    return ParityResult(float(np.min(row_cosines(reference_features, features))),
                        min_cosine_for(precision))
