"""The CLIP model options shared by every command that loads a model (as the node's
``model_*`` parameters); torch is imported only by :func:`embedder_from_args`."""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from pathlib import Path
from typing import TYPE_CHECKING

from clip_state_recognition.core.encoders import DEFAULT_BACKEND, DEFAULT_PRECISION, PRECISIONS
from clip_state_recognition.core.model_spec import (DEFAULT_MODEL_NAME, DEFAULT_PRETRAINED,
                                                    ModelSpec)

if TYPE_CHECKING:
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.core.recognizer_file import Recognizer

DEVICE_CHOICES = ("auto", "cpu", "cuda")
BACKEND_CHOICES = ("torch", "onnxruntime", "openvino", "auto")
DEFAULT_BATCH_SIZE = 32


def add_model_arguments(parser: argparse.ArgumentParser, *, devices: bool = True) -> None:
    """Add the model options (with ``devices``, also the device, precision and encoder ones)."""
    group = parser.add_argument_group("CLIP model")
    group.add_argument("--model", metavar="NAME", default=None,
                       help=f"open_clip model name (default {DEFAULT_MODEL_NAME}; with "
                       "--model-config: the name recorded in recognizer files)")
    group.add_argument("--pretrained", metavar="TAG", default=None,
                       help=f"open_clip pretrained tag (default {DEFAULT_PRETRAINED}; 'none' "
                       "for random init; with --checkpoint: the file is a local copy of this "
                       "tag's weights; ignored with --model-config)")
    group.add_argument("--checkpoint", metavar="PATH", type=Path, default=None,
                       help="local weights file for the model")
    group.add_argument("--model-config", metavar="PATH", type=Path, default=None,
                       help="local open_clip model-config JSON, or a local-dir folder with "
                       "open_clip_config.json and weights")
    if devices:
        group.add_argument("--device", choices=DEVICE_CHOICES, default="auto",
                           help="where the model runs (default auto: CUDA when available)")
        group.add_argument("--precision", choices=PRECISIONS, default=DEFAULT_PRECISION,
                           help="image-encoder precision (fp16: torch on CUDA; bf16: torch or "
                           "openvino; int8: onnxruntime; default auto: the fastest this CPU "
                           "runs natively whose decisions match torch fp32 on the "
                           "recognizers, fp32 where no recognizer judges)")
        add_encoder_arguments(parser)


def add_encoder_arguments(parser: argparse.ArgumentParser, *, backend: bool = True) -> None:
    """Add the image encoder's options (``--backend`` only if ``backend``)."""
    group = parser.add_argument_group("image encoder")
    if backend:
        group.add_argument("--backend", choices=BACKEND_CHOICES, default=DEFAULT_BACKEND,
                           help=f"image-encoder backend (default {DEFAULT_BACKEND}: the fastest "
                           "installed one that matches torch fp32 at start-up, torch on CUDA; "
                           "text stays on torch)")
    group.add_argument("--threads", type=int, default=None, metavar="N",
                       help="encoder threads (torch set_num_threads, ONNX Runtime intra-op, "
                       "OpenVINO INFERENCE_NUM_THREADS; default half the cores, at least 1)")
    group.add_argument("--cache-dir", type=Path, default=None, metavar="DIR",
                       help="where exported encoders are cached (default $CLIP_STATE_CACHE_DIR "
                       "or $XDG_CACHE_HOME/clip_state_recognition/encoders)")


def add_batch_size_argument(parser: argparse.ArgumentParser) -> None:
    """Add ``--batch-size``."""
    parser.add_argument("--batch-size", type=int, default=DEFAULT_BATCH_SIZE, metavar="B",
                        help=f"images per forward pass (default {DEFAULT_BATCH_SIZE})")


def model_spec_from_args(args: argparse.Namespace) -> ModelSpec:
    """The :class:`ModelSpec` the model options name (:meth:`ModelSpec.from_options`)."""
    return ModelSpec.from_options(name=args.model, pretrained=args.pretrained,
                                  checkpoint=args.checkpoint, config=args.model_config)


def model_given(args: argparse.Namespace) -> bool:
    """Whether any model option was given on the command line."""
    return any(getattr(args, name, None) is not None
               for name in ("model", "pretrained", "checkpoint", "model_config"))


def embedder_from_args(args: argparse.Namespace, *, parity_recognizers: Sequence[Recognizer] = (),
                       check_source: Path | None = None) -> ClipEmbedder:
    """Load the ``ClipEmbedder`` the options name; ``parity_recognizers`` judge a faster
    backend's parity on frames sampled from ``check_source`` (a bag or image folder)."""
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.fixture.check_frames import check_frames_from

    backend = getattr(args, "backend", DEFAULT_BACKEND)
    judged = parity_recognizers and backend != "torch"
    check_frames = check_frames_from(check_source) if judged else []
    return ClipEmbedder(model_spec_from_args(args), device=getattr(args, "device", "auto"),
                        precision=getattr(args, "precision", DEFAULT_PRECISION), backend=backend,
                        threads=getattr(args, "threads", None),
                        cache_dir=getattr(args, "cache_dir", None),
                        parity_recognizers=parity_recognizers, check_frames=check_frames)
