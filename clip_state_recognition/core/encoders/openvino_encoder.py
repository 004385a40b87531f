"""The exported image tower run by OpenVINO on the CPU.

The ONNX tower is converted once to OpenVINO's IR (``.xml`` + ``.bin``, kept in the encoder
cache) and compiled with ``CACHE_DIR`` pointing into the cache, so the next start loads the
compiled blob instead of compiling again. Precision is OpenVINO's
``INFERENCE_PRECISION_HINT``: ``fp32`` is ``f32`` (strict, what a CPU without AMX runs at the
same cost), ``bf16`` needs a CPU that OpenVINO reports bf16 support for (AVX-512 BF16 or
AMX).
"""

from __future__ import annotations

import time
from pathlib import Path
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.encoders.encoder_cache import EncoderCache
from clip_state_recognition.errors import ModelLoadError

PRECISION_HINTS = {"fp32": "f32", "bf16": "bf16"}


def _openvino() -> ModuleType:
    try:
        import openvino
    except ImportError as err:
        raise ModelLoadError("backend 'openvino' is not installed (pip install -r "
                             "requirements.txt); or use --backend torch") from err
    return openvino


def cpu_supports_bf16() -> bool:
    """Whether OpenVINO's CPU plugin reports native bf16 (AVX-512 BF16 or AMX)."""
    core = _openvino().Core()
    return "BF16" in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")


def ensure_ir(cache: EncoderCache, onnx_path: Path, precision: str) -> Path:
    """The cached OpenVINO IR converted from ``onnx_path``, converted now if missing."""
    target = cache.openvino_ir("fp32")
    if target.is_file() and target.with_suffix(".bin").is_file():
        return target
    openvino = _openvino()
    start = time.perf_counter()
    with cache.writing(target.parent) as staged_folder:
        staged_folder.mkdir()
        try:
            model = openvino.convert_model(str(onnx_path))
            openvino.save_model(model, str(staged_folder / target.name), compress_to_fp16=False)
        except Exception as err:  # OpenVINO raises its own kinds
            raise ModelLoadError(f"OpenVINO cannot convert {onnx_path} ({err}); delete it to "
                                 f"re-export, or use --backend onnxruntime") from err
    cache.record(**{f"export_s.{target.parent.name}":
                    round(time.perf_counter() - start, 3)})
    return target


class OpenVinoImageEncoder:
    """A compiled OpenVINO model over the cached IR.

    Args:
        ir_path: The ``.xml`` file.
        precision: ``fp32`` or ``bf16`` (see the module docstring).
        threads: ``INFERENCE_NUM_THREADS`` (one stream, latency hint).
        blob_cache: OpenVINO's ``CACHE_DIR`` for the compiled form, or ``None``.

    Raises:
        ModelLoadError: OpenVINO is missing, cannot compile the IR, or bf16 is asked for on a
            CPU without it.
    """

    backend = "openvino"

    def __init__(self, ir_path: Path, *, precision: str, threads: int,
                 blob_cache: Path | None):
        openvino = _openvino()
        if precision not in PRECISION_HINTS:
            raise ModelLoadError(f"backend 'openvino' has no precision '{precision}' "
                                 f"(one of {tuple(PRECISION_HINTS)})")
        if precision == "bf16" and not cpu_supports_bf16():
            raise ModelLoadError("precision 'bf16' on backend 'openvino' needs a CPU with bf16 "
                                 "(AVX-512 BF16 or AMX); use --precision fp32, or --backend "
                                 "onnxruntime --precision int8")
        config: dict[str, str | int] = {"INFERENCE_PRECISION_HINT": PRECISION_HINTS[precision],
                                  "INFERENCE_NUM_THREADS": threads,
                                  "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        core = openvino.Core()
        if blob_cache is not None:
            blob_cache.mkdir(parents=True, exist_ok=True)
            core.set_property({"CACHE_DIR": str(blob_cache)})
        try:
            self._compiled = core.compile_model(str(ir_path), "CPU", config)
        except Exception as err:  # OpenVINO raises its own kinds
            raise ModelLoadError(f"OpenVINO cannot compile {ir_path} ({err}); delete the "
                                 f"folder to re-convert, or use --backend torch") from err
        self._request = self._compiled.create_infer_request()
        self._output = self._compiled.output(0)
        self.threads = threads

    def encode(self, pixels: NDArray[np.float32]) -> NDArray[np.float32]:
        """``(B, 3, H, W)`` ``float32`` pixels to ``(B, D)`` ``float32`` features."""
        result = self._request.infer({0: np.ascontiguousarray(pixels)})
        return np.array(result[self._output], dtype=np.float32)
