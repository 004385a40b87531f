"""Protocols for the members this package calls on open_clip's untyped model and tokenizer."""

from __future__ import annotations

from collections.abc import Sequence
from typing import Protocol, Self

import torch


class ClipModel(Protocol):
    """An open_clip ``CLIP`` (a ``torch.nn.Module``): the members this package calls."""

    @property
    def visual(self) -> torch.nn.Module:
        """The image tower (what the ONNX and OpenVINO exports trace)."""

    @property
    def logit_scale(self) -> torch.Tensor:
        """The log of the scale CLIP multiplies cosine similarities by."""

    def encode_image(self, image: torch.Tensor) -> torch.Tensor:
        """``(B, 3, H, W)`` preprocessed pixels to ``(B, D)`` unnormalised features."""

    def encode_text(self, text: torch.Tensor) -> torch.Tensor:
        """``(N, L)`` tokens to ``(N, D)`` unnormalised features."""

    def eval(self) -> Self:
        """Switch to inference mode (``torch.nn.Module.eval``)."""

    def to(self, dtype: torch.dtype) -> Self:
        """Cast the parameters and buffers to ``dtype`` (``torch.nn.Module.to``)."""


class ClipTokenizer(Protocol):
    """An open_clip tokenizer: prompt texts to an ``(N, L)`` tensor of token ids."""

    def __call__(self, texts: Sequence[str]) -> torch.Tensor:
        """Tokenise ``texts``."""
