"""Image-encoder backends: the CLIP image tower on torch, ONNX Runtime or OpenVINO."""

from __future__ import annotations

import os
from typing import Protocol

import numpy as np
from numpy.typing import NDArray

INPUT_NAME = "pixels"
"""The exported tower's input: ``(B, 3, H, W)`` ``float32`` preprocessed pixels."""
OUTPUT_NAME = "features"
"""The exported tower's output: ``(B, D)`` ``float32`` unnormalised image features."""
BACKENDS = ("auto", "torch", "onnxruntime", "openvino")
"""``--backend`` values (``auto``: the fastest one that passes parity)."""
DEFAULT_BACKEND = "auto"
PRECISIONS = ("auto", "fp32", "fp16", "bf16", "int8")
"""``precision`` values (``auto``: the fastest this CPU runs natively at parity)."""
DEFAULT_PRECISION = "auto"
EXPORTED_BACKENDS = ("onnxruntime", "openvino")
BACKEND_PRECISIONS: dict[str, tuple[str, ...]] = {
    "torch": ("fp32", "fp16", "bf16"),
    "onnxruntime": ("fp32", "int8"),
    "openvino": ("fp32", "bf16"),
}
"""Precisions each backend runs (torch fp16 needs CUDA; OpenVINO bf16 needs a bf16 CPU)."""


class ImageEncoder(Protocol):
    """A CLIP image tower: preprocessed pixels in, unnormalised features out."""

    def encode(self, pixels: NDArray[np.float32]) -> NDArray[np.float32]:
        """``(B, 3, H, W)`` ``float32`` pixels to ``(B, D)`` ``float32`` features."""


def available_cores() -> int:
    """CPU cores this process may run on (affinity and cgroup-pinned sets respected)."""
    try:
        return max(1, len(os.sched_getaffinity(0)))
    except (AttributeError, OSError):
        return max(1, os.cpu_count() or 1)


def default_threads() -> int:
    """Encoder threads when none are given: half the cores (the rest are the robot's)."""
    return max(1, available_cores() // 2)


def backend_installed(backend: str) -> bool:
    """Whether the runtime a backend needs can be imported (torch always can here)."""
    if backend not in EXPORTED_BACKENDS:
        return backend == "torch"
    try:
        __import__(backend)
    except ImportError:
        return False
    return True
