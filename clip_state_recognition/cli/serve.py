"""``clip-state serve``: host the CLIP image and text encoders on a Triton server (PyTriton)
for robots' ``triton`` encoder backend; it runs in ``make triton-venv``'s environment."""

from __future__ import annotations

import argparse
import signal
from pathlib import Path
from typing import Any

from clip_state_recognition.cli.model_options import add_model_arguments, embedder_from_args
from clip_state_recognition.serving.triton_protocol import DEFAULT_TRITON_MODEL
from clip_state_recognition.serving.triton_serving import (LOCALHOST, ServeOptions,
                                                         prepare_environment, start_server)


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``serve`` subcommand."""
    parser = subparsers.add_parser(
        "serve", help="serve the CLIP encoders to robots over Triton (dynamic batching)",
        description="Start a Triton Inference Server (PyTriton) hosting the image and text "
        "encoders of the model, with dynamic batching across clients.")
    add_model_arguments(parser)
    defaults = ServeOptions()
    group = parser.add_argument_group("server")
    group.add_argument("--host", default=LOCALHOST,
                       help=f"address to bind (default {LOCALHOST}: this machine only)")
    group.add_argument("--http-port", type=int, default=defaults.http_port)
    group.add_argument("--grpc-port", type=int, default=defaults.grpc_port)
    group.add_argument("--metrics-port", type=int, default=defaults.metrics_port)
    group.add_argument("--triton-model", default=DEFAULT_TRITON_MODEL, metavar="NAME",
                       help="base name of the served models NAME_image and NAME_text "
                       f"(default {DEFAULT_TRITON_MODEL})")
    group.add_argument("--max-batch-size", type=int, default=defaults.max_batch_size,
                       help="most frames in one forward pass")
    group.add_argument("--max-queue-delay-ms", type=float, default=defaults.max_queue_delay_ms,
                       help="how long a request may wait for others to fill a batch")
    group.add_argument("--max-queue-size", type=int, default=defaults.max_queue_size,
                       help="queued requests beyond this are rejected at once")
    group.add_argument("--queue-timeout-s", type=float, default=defaults.queue_timeout_s,
                       help="a request still queued after this is rejected")
    group.add_argument("--grpc-tls-cert", type=Path, default=None, metavar="PEM",
                       help="serve gRPC over TLS with this certificate (with --grpc-tls-key)")
    group.add_argument("--grpc-tls-key", type=Path, default=None, metavar="PEM")
    group.add_argument("--grpc-tls-root", type=Path, default=None, metavar="PEM",
                       help="CA of client certificates: require mutual TLS")
    group.add_argument("--no-text-model", action="store_true", help="serve the image model only "
                       "(as a stock repository does); clients then encode prompts locally")
    return parser


def options_from_args(args: argparse.Namespace) -> ServeOptions:
    """The :class:`ServeOptions` the command line names."""
    return ServeOptions(host=args.host, http_port=args.http_port, grpc_port=args.grpc_port,
                        metrics_port=args.metrics_port, model=args.triton_model,
                        max_batch_size=args.max_batch_size,
                        max_queue_delay_ms=args.max_queue_delay_ms,
                        max_queue_size=args.max_queue_size, queue_timeout_s=args.queue_timeout_s,
                        grpc_tls_cert=args.grpc_tls_cert, grpc_tls_key=args.grpc_tls_key,
                        grpc_tls_root=args.grpc_tls_root, text_model=not args.no_text_model)


def _interrupt(signum: int, frame: Any) -> None:
    raise KeyboardInterrupt


def run(args: argparse.Namespace) -> int:
    """Load the model, start Triton, serve until SIGINT/SIGTERM."""
    options = options_from_args(args)
    prepare_environment()
    embedder = embedder_from_args(args)
    triton = start_server(embedder, options)
    signal.signal(signal.SIGTERM, _interrupt)
    served = f"{options.model}_image" + (f"/{options.model}_text" if options.text_model else "")
    print(f"serving {embedder.model_ref.describe()} on {embedder.device} as {served} on "
          f"http://{options.host}:{options.http_port} (grpc {options.grpc_port}, metrics "
          f"{options.metrics_port})", flush=True)
    try:
        triton.serve()
    except KeyboardInterrupt:
        pass
    finally:
        triton.stop()
    return 0
