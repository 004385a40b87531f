"""Image-encoder backends: the CLIP image tower on torch, ONNX Runtime or OpenVINO.

:class:`~clip_state_recognition.core.embedding.ClipEmbedder` preprocesses frames and hands
the ``(B, 3, H, W)`` ``float32`` pixel batch to an :class:`ImageEncoder`; the text tower stays
on torch. Modules:

* torch itself: ``TorchImageEncoder`` in :mod:`~clip_state_recognition.core.embedding`;
* :mod:`.onnx_export`: the image tower exported to ONNX once, int8 by dynamic quantisation;
* :mod:`.exported`: the exported tower run by ONNX Runtime or OpenVINO, and
  ``BundleEmbedder``, the torch-free bundle of it;
* :mod:`.cpu_features`: what this CPU runs natively (int8's weight scheme, bf16);
* :mod:`.encoder_cache`: where exports live (one folder per model identity);
* :mod:`.parity`: the start-up check against torch fp32;
* :mod:`.selection`: backend/precision/threads to a checked encoder, ``auto``, fallback.
"""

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
"""Backend names accepted by ``--backend`` (``auto``: the fastest one that passes parity)."""
DEFAULT_BACKEND = "auto"
"""The node's and the CLI's default: ONNX Runtime and OpenVINO fp32 match torch fp32 and run
faster (``doc/PERFORMANCE.md``, "Node per encoder backend"), so the fastest that passes parity
is taken."""
PRECISIONS = ("auto", "fp32", "fp16", "bf16", "int8")
"""Accepted ``precision`` values (``auto``: the fastest this CPU runs natively at parity)."""
DEFAULT_PRECISION = "auto"
"""The node's and the CLI's default precision."""
EXPORTED_BACKENDS = ("onnxruntime", "openvino")
"""The backends that run the exported ONNX image tower."""
BACKEND_PRECISIONS: dict[str, tuple[str, ...]] = {
    "torch": ("fp32", "fp16", "bf16"),
    "onnxruntime": ("fp32", "int8"),
    "openvino": ("fp32", "bf16"),
}
"""Precisions each backend runs (torch fp16 needs CUDA; OpenVINO bf16 needs a bf16 CPU).

OpenVINO has no int8 here: it runs the dynamically quantised ONNX graph slower than torch fp32;
a real OpenVINO int8 path needs NNCF weight compression."""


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
    """Encoder threads when none are given: half the cores, at least one.

    The other half is left to the robot's navigation stack.
    """
    return max(1, available_cores() // 2)


def backend_installed(backend: str) -> bool:
    """Whether the runtime a backend needs can be imported (torch always can here)."""
    module = {"onnxruntime": "onnxruntime", "openvino": "openvino"}.get(backend)
    if module is None:
        return backend == "torch"
    try:
        __import__(module)
    except ImportError:
        return False
    return True
