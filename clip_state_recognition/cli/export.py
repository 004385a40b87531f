"""``clip-state export``: every backend x precision into the node's encoder cache, checked
against torch fp32 (exit code 1 when one fails); ``--bundle``: a torch-free bundle instead."""

from __future__ import annotations

import argparse
import sys
import time
import warnings
from pathlib import Path
from typing import Any

from clip_state_recognition.cli.model_options import (add_encoder_arguments, add_model_arguments,
                                                     model_spec_from_args)
from clip_state_recognition.core.encoders import (BACKEND_PRECISIONS, EXPORTED_BACKENDS,
                                                  backend_installed)
from clip_state_recognition.errors import ClipStateError, EncoderFallbackWarning

EXIT_PARITY_FAILED = 1


def register(subparsers: Any) -> argparse.ArgumentParser:
    """Add the ``export`` subcommand."""
    parser = subparsers.add_parser(
        "export", help="export and check the fast image encoders ahead of time",
        description="Export the CLIP image tower to ONNX / OpenVINO for every backend and "
        "precision asked for, check each against torch fp32, and keep them in the encoder "
        "cache so that the node's first start on a robot exports nothing.")
    add_model_arguments(parser, devices=False)
    parser.add_argument("--backends", nargs="+", choices=EXPORTED_BACKENDS, default=None,
                        metavar="BACKEND", help="backends to export for (default: every installed "
                        f"one of {', '.join(EXPORTED_BACKENDS)})")
    parser.add_argument("--precisions", nargs="+", choices=("fp32", "bf16", "int8"), default=None,
                        metavar="PRECISION", help="precisions (default: every one the backend "
                        "has; bf16 only where the CPU has it)")
    add_encoder_arguments(parser, backend=False)
    parser.add_argument("--bundle", type=Path, default=None, metavar="DIR",
                        help="write a torch-free bundle (image tower + the recognizers' text "
                        "embeddings) into DIR")
    parser.add_argument("--recognizers", nargs="+", type=Path, default=None, metavar="FILE_OR_DIR",
                        help="recognizers whose prompts the bundle holds (with --bundle)")
    return parser


def _run_bundle(args: argparse.Namespace, embedder: Any) -> int:
    from clip_state_recognition.serving.bundle_export import export_bundle
    from clip_state_recognition.core.recognizer_file import load_recognizers

    if not args.recognizers:
        raise ClipStateError("--bundle needs --recognizers FILE_OR_DIR ... (the recognizers "
                             "whose prompt embeddings the bundle holds)")
    recognizers, errors = load_recognizers(args.recognizers, expected_model=embedder.model_ref)
    if errors:
        raise errors[0]
    if not recognizers:
        raise ClipStateError(f"no recognizer files in {', '.join(map(str, args.recognizers))}")
    precisions = [item for item in (args.precisions or ("fp32", "int8")) if item != "bf16"]
    manifest = export_bundle(embedder, recognizers, args.bundle, precisions=precisions,
                             cache_dir=args.cache_dir)
    size = sum(path.stat().st_size for path in args.bundle.iterdir() if path.is_file())
    encoders = ", ".join(f"{name} (cosine {value:.6f})"
                         for name, value in manifest["parity_min_cosine"].items())
    print(f"bundle {args.bundle}: {len(recognizers)} recognizers, {manifest['prompts']} "
          f"prompts, image encoders {encoders}, {size / 1e6:.1f} MB")
    return 0


def _pairs(args: argparse.Namespace) -> list[tuple[str, str, str | None]]:
    """``(backend, precision, reason to skip or None)`` for every combination asked for."""
    from clip_state_recognition.core.encoders.exported import cpu_supports_bf16

    backends = args.backends or [name for name in EXPORTED_BACKENDS if backend_installed(name)]
    pairs: list[tuple[str, str, str | None]] = []
    for backend in backends:
        if not backend_installed(backend):
            pairs.append((backend, "-", f"{backend} is not installed (pip install -r "
                          "requirements.txt)"))
            continue
        for precision in args.precisions or BACKEND_PRECISIONS[backend]:
            if precision not in BACKEND_PRECISIONS[backend]:
                if args.precisions and len(backends) == 1:
                    pairs.append((backend, precision, f"{backend} has no {precision}"))
            elif backend == "openvino" and precision == "bf16" and not cpu_supports_bf16():
                pairs.append((backend, precision, "this CPU has no bf16 (AVX-512 BF16/AMX)"))
            else:
                pairs.append((backend, precision, None))
    return pairs


def run(args: argparse.Namespace) -> int:
    """Export, check and report every backend x precision."""
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.core.encoders.selection import (encoder_cache_for,
                                                                select_image_encoder)

    embedder = ClipEmbedder(model_spec_from_args(args), device="cpu", threads=args.threads)
    if args.bundle is not None:
        return _run_bundle(args, embedder)
    cache = encoder_cache_for(embedder.spec, embedder.image_size, args.cache_dir)
    print(f"model {embedder.model_ref.describe()}: encoder cache {cache.folder}")
    failed = 0
    for backend, precision, skip in _pairs(args):
        if skip is not None:
            print(f"  {backend} {precision}: skipped ({skip})")
            continue
        start = time.perf_counter()
        with warnings.catch_warnings():
            warnings.simplefilter("ignore", EncoderFallbackWarning)
            choice = select_image_encoder(model=embedder.model, spec=embedder.spec,
                                          reference=embedder.torch_reference(),
                                          preprocess=embedder.preprocess_config,
                                          backend=backend, precision=precision,
                                          threads=embedder.threads, cache_dir=args.cache_dir)
        seconds = time.perf_counter() - start
        if choice.fallback_reason is not None:
            failed += 1
            print(f"  {backend} {precision}: FAILED, would fall back to {choice.backend} "
                  f"{choice.precision} ({choice.fallback_reason})")
            continue
        assert choice.parity is not None
        print(f"  {backend} {precision}: ready in {seconds:.1f} s, embedding cosine vs torch "
              f"fp32 {choice.parity.min_cosine:.6f} (needs >= {choice.parity.required})")
    if failed:
        print(f"clip-state export: {failed} backend(s) failed the parity check; the node "
              f"would run fp32 for them", file=sys.stderr)
        return EXIT_PARITY_FAILED
    return 0
