"""Backend, precision and threads to a checked image encoder: the fastest candidate that passes
:mod:`.parity`; else (one ``EncoderFallbackWarning``) the same backend at fp32, else torch."""

from __future__ import annotations

import statistics
import timeit
import warnings
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import torch
from numpy.typing import NDArray

from clip_state_recognition.core.clip_model import ClipModel
from clip_state_recognition.core.encoders import (BACKEND_PRECISIONS, BACKENDS, EXPORTED_BACKENDS,
                                                  PRECISIONS, ImageEncoder, backend_installed)
from clip_state_recognition.core.encoders.cpu_features import cpu_features
from clip_state_recognition.core.encoders.encoder_cache import EncoderCache, cache_root
from clip_state_recognition.core.embedders import cache_key, model_identity
from clip_state_recognition.core.encoders.onnx_export import ensure_onnx, int8_scheme
from clip_state_recognition.core.encoders.parity import (MAX_CHECK_FRAMES, DecisionScorer,
                                                         ParityProbe, ParityResult, check_pixels)
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.preprocess import PreprocessConfig
from clip_state_recognition.errors import EncoderFallbackWarning, ModelLoadError

AUTO_TIMING_CALLS = 5
REDUCED_PRECISION_MIN_GAIN = 0.10
"""How much faster than the fastest fp32 candidate a reduced precision must be to be chosen
(near-ties go to fp32, whose decisions are torch's)."""


@dataclass(frozen=True)
class CandidateReport:
    """One backend and precision tried at start-up (``problem``: why it was not used)."""

    backend: str
    precision: str
    parity: ParityResult | None = None
    ms_per_frame: float | None = None
    problem: str | None = None

    @property
    def label(self) -> str:
        return f"{self.backend} {self.precision}"


@dataclass(frozen=True)
class EncoderChoice:
    """The encoder the embedder runs, and how it was chosen (``parity``: ``None`` for torch)."""

    encoder: ImageEncoder
    backend: str
    precision: str
    threads: int
    parity: ParityResult | None = None
    fallback_reason: str | None = None
    candidates: tuple[CandidateReport, ...] = ()
    cpu: str = ""

    @property
    def rejected(self) -> tuple[str, ...]:
        """``"<backend> <precision>: why"`` for each candidate not used."""
        return tuple(f"{item.label}: {item.problem}" for item in self.candidates
                     if item.problem is not None)


def check_backend_precision(backend: str, precision: str) -> None:
    """Refuse unknown backends and precisions a backend does not have (``ModelLoadError``)."""
    if backend not in BACKENDS:
        raise ModelLoadError(f"backend '{backend}' is not one of {BACKENDS}")
    if precision not in PRECISIONS:
        raise ModelLoadError(f"precision '{precision}' is not one of {PRECISIONS}")
    if backend == "auto" or precision == "auto":
        return
    if precision not in BACKEND_PRECISIONS[backend]:
        others = [name for name, values in BACKEND_PRECISIONS.items() if precision in values]
        hint = f"; backends with it: {', '.join(others)}" if others else ""
        raise ModelLoadError(f"backend '{backend}' has no precision '{precision}' (it has "
                             f"{', '.join(BACKEND_PRECISIONS[backend])}){hint}")


def encoder_cache_for(spec: ModelSpec, image_size: tuple[int, int],
                      cache_dir: str | Path | None) -> EncoderCache:
    """The export folder of ``spec`` under :func:`~.encoder_cache.cache_root`."""
    return EncoderCache(cache_root(cache_dir), cache_key(spec, image_size),
                        identity=model_identity(spec))


def build_exported_encoder(backend: str, precision: str, *, visual: torch.nn.Module,
                           image_size: tuple[int, int], cache: EncoderCache,
                           threads: int) -> ImageEncoder:
    """Export (or reuse) the tower and load it into ``backend`` at ``precision``."""
    if backend not in EXPORTED_BACKENDS:
        raise ModelLoadError(f"backend '{backend}' is not an exported backend "
                             f"({', '.join(EXPORTED_BACKENDS)})")
    if not backend_installed(backend):
        raise ModelLoadError(f"backend '{backend}' is not installed (pip install -r "
                             "requirements.txt)")
    from clip_state_recognition.core.encoders import exported

    if backend == "onnxruntime":
        return exported.OnnxRuntimeImageEncoder(
            ensure_onnx(cache, visual, image_size, precision), threads=threads)
    if precision not in BACKEND_PRECISIONS["openvino"]:
        raise ModelLoadError(f"backend 'openvino' has no precision '{precision}'")
    onnx_path = ensure_onnx(cache, visual, image_size, "fp32")
    return exported.OpenVinoImageEncoder(exported.ensure_ir(cache, onnx_path, precision),
                                         precision=precision, threads=threads,
                                         blob_cache=cache.openvino_blobs(precision))


def candidates_for(backend: str, precision: str, *, judged: bool = True) -> list[tuple[str, str]]:
    """The (backend, precision) pairs a request names, in trial order (``auto`` precision:
    reduced ones only when native here and ``judged`` by recognizers)."""
    names = [backend] if backend != "auto" else [
        "torch", *(name for name in EXPORTED_BACKENDS if backend_installed(name))]
    pairs = []
    for name in names:
        for option in BACKEND_PRECISIONS[name] if precision == "auto" else (precision,):
            if option not in BACKEND_PRECISIONS[name] or (name == "torch" and option != "fp32"):
                continue
            native = option == "int8" or (option == "bf16" and cpu_features().bf16_native)
            if precision == "auto" and option != "fp32" and not (judged and native):
                continue
            pairs.append((name, option))
    return pairs


def fastest(timed: Sequence[tuple[float, str]]) -> int:
    """The index of the fastest ``(ms per frame, precision)`` pair, or of the fastest fp32 one
    when it is within ``1 + REDUCED_PRECISION_MIN_GAIN`` times a reduced precision's time."""
    best = min(range(len(timed)), key=lambda index: timed[index][0])
    exact = [index for index, (_, precision) in enumerate(timed) if precision == "fp32"]
    if timed[best][1] == "fp32" or not exact:
        return best
    closest = min(exact, key=lambda index: timed[index][0])
    if timed[closest][0] < timed[best][0] * (1 + REDUCED_PRECISION_MIN_GAIN):
        return closest
    return best


def _median_ms(encoder: ImageEncoder, pixels: NDArray[np.float32]) -> float:
    encoder.encode(pixels)
    return 1e3 * statistics.median(timeit.repeat(lambda: encoder.encode(pixels), number=1,
                                                 repeat=AUTO_TIMING_CALLS))


@dataclass
class _Trial:
    visual: torch.nn.Module
    image_size: tuple[int, int]
    cache: EncoderCache
    threads: int
    probe: ParityProbe

    def run(self, backend: str, precision: str) -> tuple[ImageEncoder | None, CandidateReport]:
        missing = cpu_features().missing_for(precision)
        if precision == "bf16" and missing:
            return None, CandidateReport(backend, precision,
                                         problem=f"refused before export: {missing}")
        try:
            encoder = build_exported_encoder(backend, precision, visual=self.visual,
                                             image_size=self.image_size, cache=self.cache,
                                             threads=self.threads)
        except ModelLoadError as err:
            return None, CandidateReport(backend, precision, problem=str(err))
        parity = self.probe.check(encoder, precision=precision)
        if parity.passed:
            return encoder, CandidateReport(backend, precision, parity)
        problem = parity.describe()
        if precision == "int8":
            problem += f" with {int8_scheme().describe()}" + (f"; {missing}" if missing else "")
        return None, CandidateReport(backend, precision, parity, problem=problem)


def select_image_encoder(*, model: ClipModel, spec: ModelSpec, reference: ImageEncoder,
                         preprocess: PreprocessConfig, backend: str, precision: str,
                         threads: int, cache_dir: str | Path | None = None,
                         scorer: DecisionScorer | None = None,
                         check_frames: Sequence[NDArray[np.uint8]] = ()) -> EncoderChoice:
    """The image encoder for ``backend``/``precision``, checked against torch ``reference``."""
    check_backend_precision(backend, precision)
    pairs = candidates_for(backend, precision, judged=scorer is not None)
    # fp32 exports match torch to a cosine of 1.000000: the probe frames are enough for them.
    frames = list(check_frames) if any(option != "fp32" for _, option in pairs) else []
    if len(frames) > MAX_CHECK_FRAMES:
        frames = [frames[int(index)] for index in
                  np.linspace(0, len(frames) - 1, MAX_CHECK_FRAMES).round()]
    pixels = check_pixels(preprocess, frames)
    trial = _Trial(model.visual, preprocess.size,
                   encoder_cache_for(spec, preprocess.size, cache_dir), threads,
                   ParityProbe(pixels, reference.encode(pixels), scorer))
    cpu = cpu_features().describe()
    timed = len(pairs) > 1
    passed: list[tuple[float, ImageEncoder, CandidateReport]] = []
    reports: list[CandidateReport] = []
    for name, option in pairs:  # torch is a candidate at fp32 only, with no parity to check
        candidate, report = ((reference, CandidateReport(name, option)) if name == "torch"
                             else trial.run(name, option))
        if candidate is not None:
            ms = _median_ms(candidate, pixels[:1]) if timed else None
            report = CandidateReport(name, option, report.parity, ms_per_frame=ms)
            passed.append((ms or 0.0, candidate, report))
        reports.append(report)
    if passed:
        _, encoder, best = passed[fastest([(ms, item.precision) for ms, _, item in passed])]
        return EncoderChoice(encoder, best.backend, best.precision, threads, best.parity,
                             candidates=tuple(reports), cpu=cpu)
    reason = "; ".join(f"{item.label}: {item.problem}" for item in reports) or \
        f"no installed backend has precision {precision}"
    encoder, report = reference, CandidateReport("torch", "fp32")
    if precision in ("bf16", "int8") and backend in EXPORTED_BACKENDS:
        fp32_encoder, fp32_report = trial.run(backend, "fp32")
        reports.append(fp32_report)
        if fp32_encoder is not None:
            encoder, report = fp32_encoder, fp32_report
    warnings.warn(f"image encoder {backend} {precision} not used, running {report.label} "
                  f"instead: {reason}", EncoderFallbackWarning, stacklevel=3)
    return EncoderChoice(encoder, report.backend, report.precision, threads, report.parity,
                         fallback_reason=reason, candidates=tuple(reports), cpu=cpu)
