"""Host any image/text encoder on a Triton Inference Server (PyTriton) with dynamic batching.

PyTriton 0.7.0 needs numpy 1 and libpython on ``LD_LIBRARY_PATH`` (set here), so the server
runs in its own environment (``make triton-venv``); clients need neither."""

from __future__ import annotations

import os
import sysconfig
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import Any, Protocol

import numpy as np

from clip_state_recognition.core.embedders import ClipLikeEmbedder, EncoderIdentity
from clip_state_recognition.core.preprocess import PreprocessConfig
from clip_state_recognition.serving.triton_protocol import (DEFAULT_TRITON_MODEL, EMBEDDING_OUTPUT,
                                                          IMAGE_INPUT, TEXT_INPUT,
                                                          identity_parameters, image_model_name,
                                                          text_model_name)
from clip_state_recognition.errors import ServeError

LOCALHOST = "127.0.0.1"
SERVE_COMMAND = "'.venv-triton/bin/python -m clip_state_recognition.cli.main serve'"


class ServableEncoder(ClipLikeEmbedder, Protocol):
    """What the server needs of an encoder backend."""

    @property
    def logit_scale(self) -> float:
        """CLIP's temperature."""

    @property
    def embedding_dim(self) -> int:
        """Length of every embedding."""

    @property
    def preprocess_config(self) -> PreprocessConfig:
        """How frames are cropped for it."""

    @property
    def device(self) -> str:
        """Where it runs."""


@dataclass(frozen=True)
class ServeOptions:
    """``clip-state serve``'s options; without ``text_model`` clients encode prompts locally."""

    host: str = LOCALHOST
    http_port: int = 8000
    grpc_port: int = 8001
    metrics_port: int = 8002
    model: str = DEFAULT_TRITON_MODEL
    max_batch_size: int = 16
    max_queue_delay_ms: float = 2.0
    max_queue_size: int = 64
    queue_timeout_s: float = 5.0
    grpc_tls_cert: Path | None = None
    grpc_tls_key: Path | None = None
    grpc_tls_root: Path | None = None
    log_verbose: int = 0
    text_model: bool = True


def prepare_environment() -> None:
    """Check numpy and PyTriton and put libpython on ``LD_LIBRARY_PATH`` for Triton's child."""
    if int(np.__version__.split(".")[0]) >= 2:
        raise ServeError(
            f"numpy {np.__version__}: PyTriton 0.7.0's Triton Python backend needs numpy<2 "
            f"(under numpy 2 it answers empty tensors); run 'make triton-venv' and start the "
            f"server with {SERVE_COMMAND}")
    try:
        import pytriton  # noqa: F401
    except ImportError as err:
        raise ServeError(f"PyTriton is not installed here; run 'make triton-venv' and start "
                         f"the server with {SERVE_COMMAND}") from err
    library_dir = str(sysconfig.get_config_var("LIBDIR") or Path(os.__file__).parents[1])
    current = os.environ.get("LD_LIBRARY_PATH", "")
    if library_dir not in current.split(":"):
        os.environ["LD_LIBRARY_PATH"] = ":".join(part for part in (library_dir, current) if part)


def _image_function(encoder: ServableEncoder) -> Callable[..., dict[str, np.ndarray]]:
    from pytriton.decorators import batch

    @batch
    def infer(**inputs: np.ndarray) -> dict[str, np.ndarray]:
        crops = inputs[IMAGE_INPUT]
        embeddings = encoder.embed_images([np.ascontiguousarray(crop) for crop in crops])
        return {EMBEDDING_OUTPUT: np.asarray(embeddings, dtype=np.float32)}

    return infer


def _text_function(encoder: ServableEncoder) -> Callable[..., dict[str, np.ndarray]]:
    from pytriton.decorators import batch

    @batch
    def infer(**inputs: np.ndarray) -> dict[str, np.ndarray]:
        prompts = [item.decode("utf-8") if isinstance(item, bytes) else str(item)
                   for item in inputs[TEXT_INPUT].reshape(-1)]
        return {EMBEDDING_OUTPUT: np.asarray(encoder.embed_texts(prompts), dtype=np.float32)}

    return infer


def _triton_config(options: ServeOptions) -> Any:
    from pytriton.triton import TritonConfig

    tls: dict[str, Any] = {}
    if options.grpc_tls_cert is not None or options.grpc_tls_key is not None:
        if options.grpc_tls_cert is None or options.grpc_tls_key is None:
            raise ServeError("gRPC TLS needs both --grpc-tls-cert and --grpc-tls-key")
        for path in (options.grpc_tls_cert, options.grpc_tls_key, options.grpc_tls_root):
            if path is not None and not Path(path).is_file():
                raise ServeError(f"TLS file {path} does not exist")
        tls = {"grpc_use_ssl": True, "grpc_server_cert": Path(options.grpc_tls_cert),
               "grpc_server_key": Path(options.grpc_tls_key)}
        if options.grpc_tls_root is not None:
            tls.update(grpc_use_ssl_mutual=True, grpc_root_cert=Path(options.grpc_tls_root))
    return TritonConfig(http_address=options.host, http_port=options.http_port,
                        grpc_address=options.host, grpc_port=options.grpc_port,
                        metrics_address=options.host, metrics_port=options.metrics_port,
                        allow_gpu_metrics=False, log_verbose=options.log_verbose,
                        exit_timeout_secs=2, **tls)


def _model_config(options: ServeOptions) -> Any:
    from pytriton.model_config import DynamicBatcher, ModelConfig, QueuePolicy, TimeoutAction

    policy = QueuePolicy(timeout_action=TimeoutAction.REJECT,
                         default_timeout_microseconds=int(options.queue_timeout_s * 1e6),
                         allow_timeout_override=True, max_queue_size=options.max_queue_size)
    batcher = DynamicBatcher(max_queue_delay_microseconds=int(options.max_queue_delay_ms * 1e3),
                             default_queue_policy=policy)
    return ModelConfig(max_batch_size=options.max_batch_size, batcher=batcher)


def _announce_identity(triton: Any, parameters: dict[str, str]) -> None:
    """Put the identity into every bound model's ``parameters`` (no public PyTriton way)."""
    models = list(getattr(getattr(triton, "_model_manager", None), "models", []))
    if not models or not all(hasattr(model, "_get_triton_model_config") for model in models):
        raise ServeError("this PyTriton version cannot announce the model identity; install "
                         "the version pinned in requirements-triton.txt")
    for model in models:
        model._get_triton_model_config().backend_parameters.update(parameters)


def start_server(encoder: ServableEncoder, options: ServeOptions) -> Any:
    """Start Triton with ``encoder``'s models bound; return it running (``.stop()`` it)."""
    prepare_environment()
    if options.max_batch_size < 1 or options.max_queue_size < 1:
        raise ServeError("--max-batch-size and --max-queue-size must be at least 1")
    from pytriton.model_config import Tensor
    from pytriton.triton import Triton

    identity = EncoderIdentity(model_ref=encoder.model_ref, device=str(encoder.device),
                               embedding_dim=int(encoder.embedding_dim),
                               logit_scale=float(encoder.logit_scale),
                               preprocess=encoder.preprocess_config)
    height, width = identity.preprocess.size
    triton = Triton(config=_triton_config(options))
    triton.bind(model_name=image_model_name(options.model), infer_func=_image_function(encoder),
                inputs=[Tensor(name=IMAGE_INPUT, dtype=np.uint8, shape=(height, width, 3))],
                outputs=[Tensor(name=EMBEDDING_OUTPUT, dtype=np.float32,
                                shape=(identity.embedding_dim,))],
                config=_model_config(options))
    if options.text_model:
        triton.bind(model_name=text_model_name(options.model),
                    infer_func=_text_function(encoder),
                    inputs=[Tensor(name=TEXT_INPUT, dtype=np.bytes_, shape=(1,))],
                    outputs=[Tensor(name=EMBEDDING_OUTPUT, dtype=np.float32,
                                    shape=(identity.embedding_dim,))],
                    config=_model_config(options))
    _announce_identity(triton, identity_parameters(identity))
    try:
        triton.run()
    except Exception as err:  # PyTriton raises many kinds
        triton.stop()
        raise ServeError(f"Triton failed to start on {options.host} (ports {options.http_port}, "
                         f"{options.grpc_port}, {options.metrics_port}): {err}; are the ports "
                         f"free?") from err
    return triton
