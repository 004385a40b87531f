"""Backend parity on ViT-B-32 with random weights (the real CLIP's architecture and cost).

Slow (the export and int8 quantisation take about 15 s, the torch reference a few more), so
it runs under ``make test-slow`` (``pytest -m slow``), which ``.ci/run`` runs too. The export
happens once per session into a temporary cache.
"""

from __future__ import annotations

import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.encoders.exported import cpu_supports_bf16
from clip_state_recognition.core.encoders.parity import probe_frames
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.errors import EncoderFallbackWarning

pytestmark = pytest.mark.slow
torch.set_num_threads(1)
VIT = ModelSpec(name="ViT-B-32", pretrained=None)
PAIRS = [("onnxruntime", "fp32"), ("onnxruntime", "int8"), ("openvino", "fp32"),
         pytest.param("openvino", "bf16", marks=pytest.mark.skipif(
             not cpu_supports_bf16(), reason="this CPU has no bf16"))]


@pytest.fixture(scope="session")
def vit_cache(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("vit_encoder_cache")


@pytest.fixture(scope="session")
def vit_reference() -> tuple[ClipEmbedder, list[np.ndarray], np.ndarray]:
    embedder = ClipEmbedder(VIT, device="cpu", threads=1)
    frames = probe_frames(4, height=480, width=640)
    return embedder, frames, embedder.embed_images(frames)


@pytest.mark.parametrize(("backend", "precision"), PAIRS)
def test_vit_b32_backend_matches_torch_fp32(backend: str, precision: str, vit_cache: Path,
                                            vit_reference: tuple[ClipEmbedder,
                                                                 list[np.ndarray],
                                                                 np.ndarray]):
    """fp32 always runs; int8 (this CPU's weight scheme) and bf16 run at a cosine of 0.995, or
    fall back to the backend's fp32 with one warning that says why."""
    _, frames, expected = vit_reference
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EncoderFallbackWarning)
        embedder = ClipEmbedder(VIT, device="cpu", backend=backend, precision=precision,
                                threads=1, cache_dir=vit_cache)
    messages = [str(item.message) for item in caught
                if issubclass(item.category, EncoderFallbackWarning)]
    if (embedder.backend, embedder.precision) != (backend, precision):
        assert precision != "fp32", messages
        (message,) = messages
        assert f"running {backend} fp32 instead" in message and "cosine" in message
        assert (embedder.backend, embedder.precision) == (backend, "fp32")
        precision = "fp32"
    else:
        assert not messages
    cosines = np.sum(embedder.embed_images(frames) * expected, axis=1)
    assert cosines.min() >= (0.9999 if precision == "fp32" else 0.995)
    batch = embedder.embed_images(frames[:1] * 4)
    np.testing.assert_allclose(batch, np.repeat(batch[:1], 4, axis=0), atol=1e-5)
