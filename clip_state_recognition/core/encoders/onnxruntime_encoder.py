"""The exported image tower run by ONNX Runtime (CPU execution provider)."""

from __future__ import annotations

from pathlib import Path

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.encoders import INPUT_NAME
from clip_state_recognition.errors import ModelLoadError


class OnnxRuntimeImageEncoder:
    """An ``onnxruntime.InferenceSession`` over the cached ONNX tower.

    Args:
        model_path: The ``.onnx`` file (fp32 or int8).
        threads: Intra-op threads (inter-op: 1, sequential execution). Worker threads do not
            spin between calls, so an idle encoder leaves its cores to other processes.

    Raises:
        ModelLoadError: onnxruntime is missing or cannot load the file.
    """

    backend = "onnxruntime"

    def __init__(self, model_path: Path, *, threads: int):
        try:
            import onnxruntime
        except ImportError as err:
            raise ModelLoadError("backend 'onnxruntime' is not installed (pip install -r "
                                 "requirements.txt); or use --backend torch") from err
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3
        try:
            self._session = onnxruntime.InferenceSession(
                str(model_path), options, providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own kinds
            raise ModelLoadError(f"onnxruntime cannot load {model_path} ({err}); delete the "
                                 f"file to re-export it, or use --backend torch") from err
        self.threads = threads

    def encode(self, pixels: NDArray[np.float32]) -> NDArray[np.float32]:
        """``(B, 3, H, W)`` ``float32`` pixels to ``(B, D)`` ``float32`` features."""
        (features,) = self._session.run(None, {INPUT_NAME: np.ascontiguousarray(pixels)})
        return np.asarray(features, dtype=np.float32)
