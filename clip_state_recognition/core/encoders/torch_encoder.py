"""The image tower run by torch (today's path; the parity reference at fp32)."""

from __future__ import annotations

import numpy as np
import torch
from numpy.typing import NDArray

from clip_state_recognition.core.clip_model import ClipModel


class TorchImageEncoder:
    """``model.encode_image`` on the model's device, with inputs cast to its precision.

    Args:
        model: The open_clip model (eval mode), at the precision it was loaded with.
        device: Where it lives.
        dtype: The input dtype (``float32``, ``float16`` or ``bfloat16``).
    """

    backend = "torch"

    def __init__(self, model: ClipModel, *, device: torch.device, dtype: torch.dtype):
        self._model = model
        self._device = device
        self._dtype = dtype

    def encode(self, pixels: NDArray[np.float32]) -> NDArray[np.float32]:
        """``(B, 3, H, W)`` ``float32`` pixels to ``(B, D)`` ``float32`` features."""
        batch = torch.from_numpy(pixels).to(self._device, dtype=self._dtype, non_blocking=True)
        with torch.inference_mode():
            features = self._model.encode_image(batch)
        return features.float().cpu().numpy()
