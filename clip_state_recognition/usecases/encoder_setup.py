"""Which encoder runs, from the node's (or the CLI's) options: local, exported bundle or Triton.

Non-torch local backends run what a child process chose (:mod:`.prepared_encoder`)."""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import TYPE_CHECKING, Protocol

from clip_state_recognition.core.embedders import IdentifiedEncoder
from clip_state_recognition.core.encoders import BACKEND_PRECISIONS, backend_installed
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.recognizer_file import Recognizer
from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.serving.triton_protocol import DEFAULT_TRITON_MODEL
from clip_state_recognition.usecases.prepared_encoder import (encode_texts_in_child,
                                                              prepare_encoder, prepare_request)

if TYPE_CHECKING:
    from clip_state_recognition.serving.triton_client import TritonEncoder

LOCAL_BACKENDS = ("torch", "onnxruntime", "openvino", "auto")
NODE_BACKENDS = (*LOCAL_BACKENDS, "triton")
DEFAULT_TRITON_URL = "http://127.0.0.1:8000"
DEFAULT_TRITON_TIMEOUT_S = 2.0


@dataclass(frozen=True)
class EncoderOptions:
    """The node's encoder parameters: ``threads`` ``None`` or ``0`` is half the cores;
    ``parity_frames`` (a bag or image folder) check a reduced precision (``None``: rendered)."""

    backend: str = "torch"
    precision: str = "fp32"
    device: str = "auto"
    threads: int | None = None
    cache_dir: Path | None = None
    bundle: Path | None = None
    triton_url: str = DEFAULT_TRITON_URL
    triton_model: str = DEFAULT_TRITON_MODEL
    triton_model_version: str = ""
    triton_timeout_s: float = DEFAULT_TRITON_TIMEOUT_S
    triton_ca_file: Path | None = None
    parity_frames: Path | None = None

    @property
    def remote(self) -> bool:
        """Whether the encoder runs on a Triton server (no local model)."""
        return self.backend == "triton"

    @property
    def encoder_threads(self) -> int | None:
        """``threads`` for the embedders (``None`` for the default)."""
        return self.threads if self.threads else None


def check_options(options: EncoderOptions) -> None:
    """Refuse option combinations that cannot run (naming the parameter), before loading."""
    if options.backend not in NODE_BACKENDS:
        raise ClipStateError(f"parameter backend: '{options.backend}' is not one of "
                             f"{', '.join(NODE_BACKENDS)}")
    if options.threads is not None and options.threads < 0:
        raise ClipStateError(f"parameter threads: {options.threads} is negative; give 0 for "
                             "half the cores or a positive count")
    if options.remote:
        if options.bundle is not None:
            raise ClipStateError("parameters backend 'triton' and encoder_bundle exclude each "
                                 "other: the server encodes; clear encoder_bundle")
        if options.triton_timeout_s <= 0:
            raise ClipStateError(f"parameter triton_timeout_s: {options.triton_timeout_s} "
                                 "must be positive")
        return
    if options.precision == "auto":
        return
    if options.bundle is not None:
        backend = bundle_backend(options)
        if options.precision not in BACKEND_PRECISIONS[backend]:
            raise ClipStateError(
                f"parameter precision: '{options.precision}' is not available for the "
                f"bundle on {backend} (it has {', '.join(BACKEND_PRECISIONS[backend])})")
        return
    if options.backend != "auto" and options.precision not in BACKEND_PRECISIONS[options.backend]:
        others = [name for name, values in BACKEND_PRECISIONS.items()
                  if options.precision in values]
        raise ClipStateError(
            f"parameter precision: backend '{options.backend}' has no '{options.precision}' "
            f"(it has {', '.join(BACKEND_PRECISIONS[options.backend])}; backends with it: "
            f"{', '.join(others) or 'none'})")


def bundle_backend(options: EncoderOptions) -> str:
    """The runtime a bundle runs on: ``auto``/``torch`` take ONNX Runtime when installed."""
    if options.backend in ("onnxruntime", "openvino"):
        return options.backend
    if backend_installed("onnxruntime") or not backend_installed("openvino"):
        return "onnxruntime"
    return "openvino"


class ChoiceSummary(Protocol):
    """How an encoder was chosen (``EncoderChoice``, ``PreparedChoice``)."""

    @property
    def fallback_reason(self) -> str | None:
        """Why what was asked for is not what runs, or ``None``."""

    @property
    def rejected(self) -> tuple[str, ...]:
        """The candidates not taken, each with why."""

    @property
    def cpu(self) -> str:
        """The CPU it was chosen on."""


def build_local_embedder(spec: ModelSpec, options: EncoderOptions, *,
                         warn: Callable[[str], object], info: Callable[[str], object],
                         recognizer_paths: Sequence[Path] = ()
                         ) -> tuple[IdentifiedEncoder, ChoiceSummary | None]:
    """The local embedder the options name, and how it was chosen (``None``: a user's bundle,
    which names its own model); ``recognizer_paths`` give the prompts and judge the parity."""
    check_options(options)
    if options.remote:
        raise ClipStateError("backend 'triton' loads no local model; connect to the server")
    if options.bundle is not None:
        from clip_state_recognition.core.encoders.exported import BundleEmbedder

        # A bundle has no torch to check a reduced precision against: auto runs its fp32 tower.
        precision = "fp32" if options.precision == "auto" else options.precision
        return BundleEmbedder(options.bundle, backend=bundle_backend(options),
                              precision=precision, threads=options.encoder_threads), None
    precision, choice = options.precision, None
    if options.backend != "torch":
        folder, choice = prepare_encoder(prepare_request(
            spec, backend=options.backend, precision=options.precision, device=options.device,
            threads=options.encoder_threads, cache_dir=options.cache_dir,
            parity_frames=options.parity_frames, recognizer_paths=recognizer_paths), log=info)
        for message in choice.warnings:
            warn(message)
        if choice.backend != "torch":
            from clip_state_recognition.core.encoders.exported import BundleEmbedder

            return BundleEmbedder(folder, backend=choice.backend, precision=choice.precision,
                                  threads=options.encoder_threads,
                                  encode_missing=partial(encode_texts_in_child, folder,
                                                         log=info)), choice
        precision = choice.precision
    from clip_state_recognition.core.embedding import ClipEmbedder

    embedder = ClipEmbedder(spec, device=options.device, precision=precision, backend="torch",
                            threads=options.encoder_threads, cache_dir=options.cache_dir)
    return embedder, choice or embedder.encoder_choice


def rejudged_embedder(spec: ModelSpec, options: EncoderOptions, running: EncoderSummary | None, *,
                      warn: Callable[[str], object], info: Callable[[str], object],
                      recognizer_paths: Sequence[Path]
                      ) -> tuple[IdentifiedEncoder, ChoiceSummary | None] | None:
    """The reload's embedder, judged again on its recognizers if a reduced precision runs."""
    if running is None or running.precision not in ("int8", "bf16") or options.remote \
            or options.bundle is not None or options.backend == "torch":
        return None
    return build_local_embedder(spec, options, warn=warn, info=info,
                                recognizer_paths=recognizer_paths)


def connect_remote(options: EncoderOptions) -> TritonEncoder:
    """A client of the Triton server the options name (one connection attempt)."""
    from clip_state_recognition.serving.triton_client import TritonEncoder

    return TritonEncoder(options.triton_url, model=options.triton_model,
                         version=options.triton_model_version,
                         timeout_s=options.triton_timeout_s, ca_file=options.triton_ca_file)


def split_by_bundle(recognizers: Sequence[Recognizer], embedder: object
                    ) -> tuple[list[Recognizer], list[str]]:
    """The recognizers a bundle embedder can score, and one refusal line per other one."""
    stored = getattr(embedder, "prompts", None)
    if stored is None or getattr(embedder, "encodes_new_prompts", False):
        return list(recognizers), []
    known = set(stored)
    kept, refused = [], []
    for recognizer in recognizers:
        missing = [text for text in recognizer.texts if text not in known]
        if not missing:
            kept.append(recognizer)
            continue
        refused.append(
            f"recognizer '{recognizer.name}' ({recognizer.source}): {len(missing)} of its "
            f"prompts are not in the encoder bundle (e.g. '{missing[0]}'); re-export the "
            "bundle with it on a machine with torch (clip-state export --bundle DIR "
            "--recognizers ...)")
    return kept, refused


@dataclass(frozen=True)
class EncoderSummary:
    """What encodes, for logs: the backend running, why (``fallback``), what was rejected."""

    backend: str
    precision: str
    device: str
    threads: int | None = None
    url: str = ""
    fallback: str = ""
    cpu: str = ""
    rejected: str = ""


def encoder_summary(embedder: object, options: EncoderOptions,
                    choice: ChoiceSummary | None = None) -> EncoderSummary:
    """Describe a built embedder or connected client (``choice``: how it was chosen)."""
    if options.remote:
        device = getattr(embedder, "device", None)
        if device is None:
            raise AttributeError(f"'{type(embedder).__name__}' object has no attribute 'device'")
        return EncoderSummary("triton", "server", str(device), None,
                              url=str(getattr(embedder, "url", options.triton_url)))
    backend = str(getattr(embedder, "backend", options.backend))
    if options.bundle is not None:
        backend = f"bundle:{backend}"
    fallback = str(getattr(choice, "fallback_reason", None) or "")
    rejected = "" if choice is None or fallback else "; ".join(choice.rejected)
    return EncoderSummary(backend, str(getattr(embedder, "precision", options.precision)),
                          str(getattr(embedder, "device", "cpu")),
                          getattr(embedder, "threads", None), fallback=fallback,
                          cpu=str(getattr(choice, "cpu", "")), rejected=rejected)
