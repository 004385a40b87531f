"""A Triton model repository for a stock server: the image tower in ONNX plus ``config.pbtxt``.

:func:`write_triton_repository` writes::

    DIR/<base>_image/config.pbtxt      onnxruntime_onnx, dynamic batching, model identity
    DIR/<base>_image/1/model.onnx      uint8 HxWx3 crop in, L2-normalised embedding out

No text model: the client encodes prompts locally (``text_embedder``).
"""

from __future__ import annotations

import json
import warnings
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from clip_state_recognition.core.embedders import EncoderIdentity
from clip_state_recognition.core.encoders.onnx_export import ONNX_OPSET, torchscript_onnx_export
from clip_state_recognition.serving.triton_protocol import (DEFAULT_TRITON_MODEL, EMBEDDING_OUTPUT,
                                                          IMAGE_INPUT, identity_parameters,
                                                          image_model_name)
from clip_state_recognition.errors import ModelLoadError

if TYPE_CHECKING:
    from clip_state_recognition.core.embedding import ClipEmbedder

ONNX_FILE = "model.onnx"
CONFIG_FILE = "config.pbtxt"


@dataclass(frozen=True)
class RepositoryOptions:
    """``clip-state triton-repo``'s options (``instance_kind``: ``KIND_GPU`` or ``KIND_CPU``)."""

    model: str = DEFAULT_TRITON_MODEL
    version: int = 1
    max_batch_size: int = 32
    max_queue_delay_ms: float = 2.0
    max_queue_size: int = 128
    queue_timeout_s: float = 5.0
    instance_kind: str = "KIND_GPU"


_quoted = json.dumps  # protobuf text format quotes strings as JSON does


def config_text(identity: EncoderIdentity, options: RepositoryOptions) -> str:
    """The ``config.pbtxt`` (protobuf text format of Triton's ModelConfig) of the image model."""
    height, width = identity.preprocess.size
    parameters = "\n".join(
        f"parameters {{ key: {_quoted(key)} value {{ string_value: {_quoted(value)} }} }}"
        for key, value in sorted(identity_parameters(identity).items()))
    return f"""name: {_quoted(image_model_name(options.model))}
platform: "onnxruntime_onnx"
max_batch_size: {options.max_batch_size}
input [
  {{ name: {_quoted(IMAGE_INPUT)} data_type: TYPE_UINT8 dims: [ {height}, {width}, 3 ] }}
]
output [
  {{ name: {_quoted(EMBEDDING_OUTPUT)} data_type: TYPE_FP32 dims: [ {identity.embedding_dim} ] }}
]
dynamic_batching {{
  max_queue_delay_microseconds: {int(options.max_queue_delay_ms * 1000)}
  default_queue_policy {{
    timeout_action: REJECT
    default_timeout_microseconds: {int(options.queue_timeout_s * 1e6)}
    allow_timeout_override: true
    max_queue_size: {options.max_queue_size}
  }}
}}
instance_group [ {{ count: 1 kind: {options.instance_kind} }} ]
{parameters}
"""


def export_image_tower(embedder: ClipEmbedder, path: Path) -> None:
    """Export ``embedder``'s image tower, with normalisation, to ONNX at ``path``."""
    import torch

    preprocess = embedder.preprocess_config
    visual = embedder.model

    class ImageTower(torch.nn.Module):
        """uint8 ``(B, H, W, 3)`` crops to L2-normalised ``(B, D)`` embeddings."""

        mean: torch.Tensor
        std: torch.Tensor

        def __init__(self) -> None:
            super().__init__()
            self.clip = visual
            self.register_buffer("mean", torch.tensor(preprocess.mean).view(1, 3, 1, 1))
            self.register_buffer("std", torch.tensor(preprocess.std).view(1, 3, 1, 1))

        def forward(self, crops: torch.Tensor) -> torch.Tensor:
            pixels = crops.permute(0, 3, 1, 2).to(torch.float32) / 255.0
            features = self.clip.encode_image((pixels - self.mean) / self.std).float()
            return features / features.norm(dim=-1, keepdim=True).clamp_min(1e-12)

    height, width = preprocess.size
    example = torch.zeros((2, height, width, 3), dtype=torch.uint8)
    tower = ImageTower().eval().to(torch.device("cpu"))
    path.parent.mkdir(parents=True, exist_ok=True)
    try:
        with torch.inference_mode(False), torch.no_grad(), warnings.catch_warnings():
            warnings.simplefilter("ignore", DeprecationWarning)
            torchscript_onnx_export(tower, example, path,
                                    input_names=[IMAGE_INPUT], output_names=[EMBEDDING_OUTPUT],
                                    dynamic_axes={IMAGE_INPUT: {0: "batch"},
                                                  EMBEDDING_OUTPUT: {0: "batch"}},
                                    opset_version=ONNX_OPSET)
    except Exception as err:  # the exporter raises many kinds
        raise ModelLoadError(f"ONNX export of {embedder.model_ref.describe()} to {path} "
                             f"failed: {err}") from err


def write_triton_repository(embedder: ClipEmbedder, folder: Path, *,
                            options: RepositoryOptions | None = None) -> Path:
    """Write ``embedder``'s image model as a Triton model repository; returns its folder."""
    options = options or RepositoryOptions()
    folder = Path(folder)
    if folder.exists() and not folder.is_dir():
        raise ModelLoadError(f"--triton-repo {folder}: is a file; name a folder")
    identity = EncoderIdentity(model_ref=embedder.model_ref, embedding_dim=embedder.embedding_dim,
                               logit_scale=embedder.logit_scale,
                               preprocess=embedder.preprocess_config,
                               device=options.instance_kind.removeprefix("KIND_").lower())
    model_folder = folder / image_model_name(options.model)
    export_image_tower(embedder, model_folder / str(options.version) / ONNX_FILE)
    (model_folder / CONFIG_FILE).write_text(config_text(identity, options), encoding="utf-8")
    return model_folder
