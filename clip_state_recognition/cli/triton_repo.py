"""``clip-state triton-repo DIR``: a model repository a stock Triton server loads as it is
(``DIR/NAME_image/config.pbtxt`` and ``1/model.onnx``, the image tower with normalisation)."""

from __future__ import annotations

import argparse
from pathlib import Path
from typing import Any

from clip_state_recognition.cli.model_options import add_model_arguments, embedder_from_args
from clip_state_recognition.serving.triton_protocol import DEFAULT_TRITON_MODEL
from clip_state_recognition.serving.triton_repository import (RepositoryOptions,
                                                           write_triton_repository)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``triton-repo`` subcommand."""
    parser = subparsers.add_parser(
        "triton-repo", help="write a Triton model repository (ONNX image encoder)",
        description="Export the image encoder to ONNX and write a Triton model repository "
        "with dynamic batching that a stock tritonserver loads.")
    parser.add_argument("folder", type=Path, metavar="DIR", help="repository folder to write")
    add_model_arguments(parser)
    defaults = RepositoryOptions()
    parser.add_argument("--triton-model", default=DEFAULT_TRITON_MODEL, metavar="NAME",
                        help=f"base name; the model is NAME_image (default "
                        f"{DEFAULT_TRITON_MODEL})")
    parser.add_argument("--max-batch-size", type=int, default=defaults.max_batch_size)
    parser.add_argument("--max-queue-delay-ms", type=float, default=defaults.max_queue_delay_ms)
    parser.add_argument("--max-queue-size", type=int, default=defaults.max_queue_size)
    parser.add_argument("--instance-kind", choices=("KIND_GPU", "KIND_CPU"),
                        default=defaults.instance_kind,
                        help="where Triton runs the model (default KIND_GPU)")
    return parser


def run(args: argparse.Namespace) -> int:
    """Export the model and write the repository."""
    args.device = "cpu"
    embedder = embedder_from_args(args)
    options = RepositoryOptions(model=args.triton_model, max_batch_size=args.max_batch_size,
                                max_queue_delay_ms=args.max_queue_delay_ms,
                                max_queue_size=args.max_queue_size,
                                instance_kind=args.instance_kind)
    folder = write_triton_repository(embedder, args.folder, options=options)
    print(f"{folder}: {embedder.model_ref.describe()} as Triton model '{folder.name}' "
          f"(onnxruntime_onnx, max batch {options.max_batch_size})")
    return 0
