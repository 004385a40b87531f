"""Backend, precision and threads to a checked image encoder (``auto``, fallback).

For an exported backend the tower is exported (or taken from the cache), loaded, and checked
against torch fp32 on the probe frames (:mod:`.parity`). If loading or the check fails, the
encoder falls back to torch fp32 with one :class:`~clip_state_recognition.errors.
EncoderFallbackWarning` naming why. ``auto`` builds every installed backend at the requested
precision (torch fp32 too, at fp32), times the ones that pass parity on one frame and keeps
the fastest.
"""

from __future__ import annotations

import statistics
import time
import warnings
from dataclasses import dataclass, field
from pathlib import Path

from typing import Any

import numpy as np
import torch

from clip_state_recognition.core.encoders import (BACKEND_PRECISIONS, BACKENDS,
                                                  EXPORTED_BACKENDS, ImageEncoder,
                                                  backend_installed)
from clip_state_recognition.core.encoders.encoder_cache import EncoderCache, cache_root
from clip_state_recognition.core.encoders.identity import cache_key, model_identity
from clip_state_recognition.core.encoders.onnx_export import ensure_onnx
from clip_state_recognition.core.encoders.parity import ParityResult, check_parity, probe_pixels
from clip_state_recognition.core.encoders.torch_encoder import TorchImageEncoder
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.preprocess import PreprocessConfig
from clip_state_recognition.errors import EncoderFallbackWarning, ModelLoadError

AUTO_TIMING_CALLS = 5


@dataclass(frozen=True)
class CandidateReport:
    """One backend tried at start-up.

    Attributes:
        backend: The backend name.
        precision: Its precision.
        parity: Its parity result, or ``None`` when it did not load.
        ms_per_frame: Median encoder time on one frame (``auto`` only), else ``None``.
        problem: Why it was not used (load error or parity), or ``None``.
    """

    backend: str
    precision: str
    parity: ParityResult | None = None
    ms_per_frame: float | None = None
    problem: str | None = None


@dataclass(frozen=True)
class EncoderChoice:
    """The encoder the embedder runs, and how it was chosen.

    Attributes:
        encoder: The image encoder.
        backend: Its backend (``torch`` after a fallback).
        precision: Its precision (``fp32`` after a fallback).
        threads: The threads it runs with.
        parity: Its parity result (``None`` for torch, the reference).
        fallback_reason: Why the requested backend was not used, or ``None``.
        candidates: Every backend tried.
    """

    encoder: ImageEncoder
    backend: str
    precision: str
    threads: int
    parity: ParityResult | None = None
    fallback_reason: str | None = None
    candidates: tuple[CandidateReport, ...] = field(default=())


def check_backend_precision(backend: str, precision: str) -> None:
    """Refuse unknown backends and precisions a backend does not have.

    Raises:
        ModelLoadError: Naming the backend, the precision and the ones it has.
    """
    if backend not in BACKENDS:
        raise ModelLoadError(f"backend '{backend}' is not one of {BACKENDS}")
    known = ("fp32", "fp16", "bf16", "int8")
    if precision not in known:
        raise ModelLoadError(f"precision '{precision}' is not one of {known}")
    if backend == "auto":
        return
    if precision not in BACKEND_PRECISIONS[backend]:
        others = [name for name, values in BACKEND_PRECISIONS.items() if precision in values]
        hint = f"; backends with it: {', '.join(others)}" if others else ""
        raise ModelLoadError(f"backend '{backend}' has no precision '{precision}' (it has "
                             f"{', '.join(BACKEND_PRECISIONS[backend])}){hint}")


def encoder_cache_for(spec: ModelSpec, image_size: tuple[int, int],
                      cache_dir: str | Path | None) -> EncoderCache:
    """The export folder of ``spec`` under the cache root the option/environment names."""
    return EncoderCache(cache_root(cache_dir), cache_key(spec, image_size),
                        identity=model_identity(spec))


def build_exported_encoder(backend: str, precision: str, *, visual: torch.nn.Module,
                           image_size: tuple[int, int], cache: EncoderCache,
                           threads: int) -> ImageEncoder:
    """Export (or reuse) the tower and load it into ``backend`` at ``precision``.

    Raises:
        ModelLoadError: The runtime is missing, or export, conversion or loading failed.
    """
    if backend == "onnxruntime":
        from clip_state_recognition.core.encoders.onnxruntime_encoder import (
            OnnxRuntimeImageEncoder)

        if not backend_installed("onnxruntime"):
            raise ModelLoadError("backend 'onnxruntime' is not installed (pip install -r "
                                 "requirements.txt)")
        return OnnxRuntimeImageEncoder(ensure_onnx(cache, visual, image_size, precision),
                                       threads=threads)
    if backend == "openvino":
        from clip_state_recognition.core.encoders.openvino_encoder import (OpenVinoImageEncoder,
                                                                           ensure_ir)

        if not backend_installed("openvino"):
            raise ModelLoadError("backend 'openvino' is not installed (pip install -r "
                                 "requirements.txt)")
        if precision not in BACKEND_PRECISIONS["openvino"]:
            raise ModelLoadError(f"backend 'openvino' has no precision '{precision}'")
        onnx_path = ensure_onnx(cache, visual, image_size, "fp32")
        return OpenVinoImageEncoder(ensure_ir(cache, onnx_path, precision),
                                    precision=precision, threads=threads,
                                    blob_cache=cache.openvino_blobs(precision))
    raise ModelLoadError(f"backend '{backend}' is not an exported backend "
                         f"({', '.join(EXPORTED_BACKENDS)})")


def _median_ms(encoder: ImageEncoder, pixels: np.ndarray) -> float:
    encoder.encode(pixels)
    durations = []
    for _ in range(AUTO_TIMING_CALLS):
        start = time.perf_counter()
        encoder.encode(pixels)
        durations.append(time.perf_counter() - start)
    return statistics.median(durations) * 1e3


def _try_candidate(backend: str, precision: str, *, visual: torch.nn.Module,
                   image_size: tuple[int, int], cache: EncoderCache, threads: int,
                   reference: np.ndarray, pixels: np.ndarray,
                   ) -> tuple[ImageEncoder | None, CandidateReport]:
    try:
        encoder = build_exported_encoder(backend, precision, visual=visual,
                                         image_size=image_size, cache=cache, threads=threads)
    except ModelLoadError as err:
        return None, CandidateReport(backend, precision, problem=str(err))
    parity = check_parity(encoder, reference, pixels, precision=precision)
    if not parity.passed:
        return None, CandidateReport(
            backend, precision, parity,
            problem=f"embedding cosine {parity.min_cosine:.6f} vs torch fp32 is below "
                    f"{parity.required}")
    return encoder, CandidateReport(backend, precision, parity)


def _fallback(reference: ImageEncoder, *, requested: str, reason: str, threads: int,
              candidates: tuple[CandidateReport, ...]) -> EncoderChoice:
    warnings.warn(f"image encoder {requested} not used, running torch fp32 instead: {reason}",
                  EncoderFallbackWarning, stacklevel=4)
    return EncoderChoice(reference, "torch", "fp32", threads, fallback_reason=reason,
                         candidates=candidates)


def select_image_encoder(*, model: torch.nn.Module, spec: ModelSpec,
                         preprocess: PreprocessConfig, backend: str, precision: str,
                         threads: int, cache_dir: str | Path | None = None) -> EncoderChoice:
    """The image encoder for ``backend``/``precision``, checked against torch fp32.

    Args:
        model: The open_clip model at fp32 on the CPU (the reference and the export source).
        spec: What the model was loaded from (its identity names the cache folder).
        preprocess: The model's preprocessing (for the probe frames).
        backend: ``onnxruntime``, ``openvino`` or ``auto`` (``torch`` is not chosen here).
        precision: The requested precision.
        threads: Encoder threads.
        cache_dir: The cache root option, or ``None`` for the environment/XDG default.

    Raises:
        ModelLoadError: Unknown backend, or a precision the backend does not have.
    """
    check_backend_precision(backend, precision)
    reference = TorchImageEncoder(model, device=torch.device("cpu"), dtype=torch.float32)
    pixels = probe_pixels(preprocess)
    reference_features = reference.encode(pixels)
    cache = encoder_cache_for(spec, preprocess.size, cache_dir)
    options: dict[str, Any] = {
        "visual": model.visual, "image_size": preprocess.size, "cache": cache,
        "threads": threads, "reference": reference_features, "pixels": pixels}
    if backend != "auto":
        encoder, report = _try_candidate(backend, precision, **options)
        if encoder is None:
            return _fallback(reference, requested=f"{backend} {precision}",
                             reason=str(report.problem), threads=threads,
                             candidates=(report,))
        return EncoderChoice(encoder, backend, precision, threads, report.parity,
                             candidates=(report,))
    single = pixels[:1]
    timed: list[tuple[float, ImageEncoder, CandidateReport]] = []
    reports: list[CandidateReport] = []
    if precision == "fp32":
        torch_ms = _median_ms(reference, single)
        reports.append(CandidateReport("torch", "fp32", ms_per_frame=torch_ms))
        timed.append((torch_ms, reference, reports[-1]))
    for name in EXPORTED_BACKENDS:
        if precision not in BACKEND_PRECISIONS[name] or not backend_installed(name):
            continue
        encoder, report = _try_candidate(name, precision, **options)
        if encoder is not None:
            report = CandidateReport(name, precision, report.parity,
                                     ms_per_frame=_median_ms(encoder, single))
            timed.append((report.ms_per_frame or 0.0, encoder, report))
        reports.append(report)
    if not timed:
        reasons = "; ".join(f"{item.backend}: {item.problem}" for item in reports) or \
            f"no installed backend has precision {precision}"
        return _fallback(reference, requested=f"auto {precision}", reason=reasons,
                         threads=threads, candidates=tuple(reports))
    _, encoder, best = min(timed, key=lambda item: item[0])
    return EncoderChoice(encoder, best.backend, best.precision, threads, best.parity,
                         candidates=tuple(reports))
