"""CLIP image and text embeddings from any open_clip model (the only torch user besides tests);
the image tower runs on torch (:class:`TorchImageEncoder`) or exported (:mod:`.encoders`)."""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np
from numpy.typing import NDArray
import open_clip
import torch

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.clip_model import ClipModel
from clip_state_recognition.core.embedders import EncoderIdentity, LocalEncoder
from clip_state_recognition.core.encoders import ImageEncoder, default_threads
from clip_state_recognition.core.encoders.selection import (EncoderChoice, check_backend_precision,
                                                            select_image_encoder)
from clip_state_recognition.core.model_loading import (check_precision, load_model,
                                                       model_ref_of, resolve_device)
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.preprocess import PreprocessConfig, preprocess_batch
from clip_state_recognition.core.recognizer_file import Recognizer
from clip_state_recognition.core.text_cache import TextEmbeddingCache
from clip_state_recognition.errors import ModelLoadError

TEXT_BATCH = 256


def _device_for_backend(device: str, backend: str) -> torch.device:
    """The torch device; exported backends run on the CPU (``auto`` resolves to it)."""
    if backend in ("onnxruntime", "openvino"):
        if device == "cuda":
            raise ModelLoadError(f"backend '{backend}' runs on the CPU; use --device cpu (or "
                                 f"auto), or --backend torch for CUDA")
        return resolve_device("cpu")
    return resolve_device(device)


class TorchImageEncoder:
    """``model.encode_image`` on the model's device, with inputs cast to its ``dtype``."""

    backend = "torch"

    def __init__(self, model: ClipModel, *, device: torch.device, dtype: torch.dtype):
        self._model = model
        self._device = device
        self._dtype = dtype

    def encode(self, pixels: NDArray[np.float32]) -> NDArray[np.float32]:
        batch = torch.from_numpy(pixels).to(self._device, dtype=self._dtype, non_blocking=True)
        with torch.inference_mode():
            features = self._model.encode_image(batch)
        return features.float().cpu().numpy()


class ClipEmbedder(LocalEncoder):
    """L2-normalised CLIP embeddings of RGB frames and prompts, as ``float32`` NumPy arrays.

    ``fp16`` needs CUDA, ``int8`` an exported backend (``auto``: :mod:`.encoders.selection`).
    An exported ``backend`` runs on the CPU, judged by the decisions of ``parity_recognizers``
    (empty: by cosine), and falls back (``EncoderFallbackWarning``) if it cannot load or fails.
    """

    def __init__(self, spec: ModelSpec, *, device: str = "auto", precision: str = "fp32",
                 backend: str = "torch", threads: int | None = None,
                 cache_dir: str | Path | None = None,
                 parity_recognizers: Sequence[Recognizer] = (),
                 check_frames: Sequence[NDArray[np.uint8]] = ()):
        check_backend_precision(backend, precision)
        self._device = _device_for_backend(device, backend)
        if backend == "auto" and self._device.type == "cuda":
            backend = "torch"
        if backend == "torch" and precision == "auto":
            precision = "fp32"
        torch_precision = precision if backend == "torch" else "fp32"
        check_precision(torch_precision, self._device)
        if threads is not None and threads < 1:
            raise ModelLoadError(f"threads {threads}: give at least 1 (or leave it out for "
                                 f"half the cores)")
        self._threads = threads if threads is not None else default_threads()
        if self._device.type == "cpu":
            torch.set_num_threads(self._threads)
        self._spec = spec
        loaded = load_model(spec, device=self._device, precision=torch_precision)
        self._model = loaded.model.eval()
        self._tokenizer = loaded.tokenizer
        self._identity = EncoderIdentity(
            model_ref=model_ref_of(spec, loaded), embedding_dim=loaded.embed_dim,
            logit_scale=float(self._model.logit_scale.detach().exp().float().cpu().item()),
            preprocess=PreprocessConfig.from_open_clip(
                open_clip.get_model_preprocess_cfg(self._model)),
            device=self._device.type)
        self._texts = TextEmbeddingCache(self._encode_texts,
                                         embedding_dim=self._identity.embedding_dim,
                                         batch_size=TEXT_BATCH)
        if backend == "torch":
            dtype = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(precision, torch.float32)
            self._choice = EncoderChoice(
                TorchImageEncoder(self._model, device=self._device, dtype=dtype), "torch",
                precision, self._threads)
        else:
            self._choice = select_image_encoder(
                model=self._model, spec=spec, reference=self.torch_reference(),
                preprocess=self._identity.preprocess, backend=backend, precision=precision,
                threads=self._threads, cache_dir=cache_dir, check_frames=check_frames,
                scorer=RecognizerBank.build(parity_recognizers, self) if parity_recognizers
                else None)
        self._encoder: ImageEncoder = self._choice.encoder
        self._backend, self._precision = self._choice.backend, self._choice.precision

    @property
    def model(self) -> ClipModel:
        """The underlying open_clip model (in eval mode)."""
        return self._model

    def torch_reference(self) -> TorchImageEncoder:
        """The model's image tower on torch at fp32 on the CPU: the parity reference."""
        return TorchImageEncoder(self._model, device=torch.device("cpu"), dtype=torch.float32)

    @property
    def spec(self) -> ModelSpec:
        return self._spec

    @property
    def device(self) -> str:
        """``cpu`` or ``cuda``."""
        return self._device.type

    @property
    def encoder_choice(self) -> EncoderChoice:
        """How the image encoder was chosen: parity, fallback reason, ``auto``'s timings."""
        return self._choice

    def _normalised(self, features: torch.Tensor) -> NDArray[np.float32]:
        values = features.float()
        values = values / values.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return values.cpu().numpy().astype(np.float32, copy=False)

    def _embed_images(self, images: Sequence[NDArray[np.uint8]]) -> NDArray[np.float32]:
        features = self._encoder.encode(preprocess_batch(images, self._identity.preprocess))
        return self._normalised(torch.from_numpy(features))

    def _encode_texts(self, prompts: list[str]) -> NDArray[np.float32]:
        tokens = self._tokenizer(prompts).to(self._device)
        with torch.inference_mode():
            features = self._model.encode_text(tokens)
        return self._normalised(features)

    def __repr__(self) -> str:
        return (f"ClipEmbedder({self._identity.model_ref.describe()}, device={self.device}, "
                f"backend={self.backend}, precision={self._precision}, "
                f"threads={self._threads})")
