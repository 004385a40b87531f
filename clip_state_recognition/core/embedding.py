"""CLIP image and text embeddings from any open_clip model (the only torch user besides tests).

:class:`ClipEmbedder` loads the model a :class:`~clip_state_recognition.core.model_spec.ModelSpec`
names and turns RGB frames and prompts into L2-normalised ``float32`` NumPy embeddings.

Where the weights come from (``ModelSpec`` forms):
  * ``config`` is a folder: an open_clip ``local-dir`` (``open_clip_config.json`` plus
    ``open_clip_model.safetensors`` or another weights file), e.g. ``ModelSpec.fixture()``;
  * ``config`` is a JSON file: a bare open_clip model config, or a full
    ``open_clip_config.json`` (``model_cfg`` + ``preprocess_cfg``); weights from
    ``checkpoint``, or random init when there is none;
  * ``checkpoint`` alone: a local weights file for the built-in architecture ``name``;
  * ``checkpoint`` with ``name`` + ``pretrained`` tag: a local copy of that tag's weights
    (an offline robot), built as the tag needs (QuickGELU, preprocessing) and identified by
    its weights' fingerprint, so recognizers made with the downloaded tag load on it;
  * ``name`` + ``pretrained`` tag: the weights are looked up in the local Hugging Face /
    open_clip cache first; only when they are missing and the network answers are they
    downloaded, so an offline machine fails at once instead of retrying for a minute.
  * ``name`` with ``pretrained=None``: random init (for timing and plumbing only).

Random init is deterministic: the model is created right after ``torch.manual_seed(0)``
inside ``torch.random.fork_rng``, so the same spec gives the same weights in every process
(the node test and the offline CLI test rely on it) and the caller's RNG is left untouched.

Pretrained tags that open_clip marks as trained with QuickGELU (``ViT-B-32`` / ``openai``)
are built with QuickGELU, so their embeddings are those the weights were trained for.
"""

from __future__ import annotations

import contextlib
import ctypes
import difflib
import gc
import json
import logging
import os
import socket
import tempfile
import urllib.parse
from collections.abc import Iterator, Sequence
from pathlib import Path
from typing import Any, cast

import numpy as np
import open_clip
import torch
from open_clip import pretrained as open_clip_pretrained

from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.encoder_identity import EncoderIdentity, IdentifiedEncoder
from clip_state_recognition.core.encoders import ImageEncoder, default_threads
from clip_state_recognition.core.encoders.selection import (EncoderChoice,
                                                            check_backend_precision,
                                                            select_image_encoder)
from clip_state_recognition.core.encoders.torch_encoder import TorchImageEncoder
from clip_state_recognition.errors import DocumentError, ModelLoadError
from clip_state_recognition.core.weights_fingerprint import weights_fingerprint
from clip_state_recognition.core.model_spec import ModelRef, ModelSpec
from clip_state_recognition.core.preprocess import PreprocessConfig, preprocess_batch
from clip_state_recognition.core.recognizer_file import Recognizer
from clip_state_recognition.core.safe_documents import load_json, read_text
from clip_state_recognition.core.text_cache import TextEmbeddingCache

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("fp32", "fp16", "bf16", "int8")
RANDOM_INIT_SEED = 0
"""Seed set right before a randomly initialised model is created."""
TEXT_BATCH = 256
"""Prompts encoded per text forward pass."""
NETWORK_PROBE_TIMEOUT_S = 3.0
HOW_TO_PASS_WEIGHTS = ("pass a local weights file with --checkpoint PATH (node parameter "
                       "model_checkpoint)")


def _first_line(error: BaseException) -> str:
    text = str(error).strip() or type(error).__name__
    return text.splitlines()[0][:300]


@contextlib.contextmanager
def _quiet_open_clip() -> Iterator[None]:
    """Keep open_clip's info/warning log lines (e.g. 'initialized randomly') off stderr."""
    logger = logging.getLogger("open_clip")
    previous = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(previous)


def resolve_device(device: str) -> torch.device:
    """Turn ``auto``/``cpu``/``cuda`` into a torch device (``auto``: CUDA when available).

    Raises:
        ModelLoadError: Unknown device name, or ``cuda`` on a machine without CUDA.
    """
    if device not in DEVICES:
        raise ModelLoadError(f"device '{device}' is not one of {DEVICES}")
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ModelLoadError("device 'cuda' requested but torch sees no CUDA device; "
                             "use device 'cpu' or 'auto'")
    return torch.device(device)


def check_precision(precision: str, device: torch.device) -> None:
    """Refuse precisions the device cannot run.

    fp16 needs CUDA (half-precision matrix products on CPU are slow or missing, so it is an
    error, not a silent fallback); bf16 runs on CPU and on CUDA devices that support it.

    Raises:
        ModelLoadError: Unknown precision or one the device does not support.
    """
    if precision not in PRECISIONS:
        raise ModelLoadError(f"precision '{precision}' is not one of {PRECISIONS}")
    if precision == "int8":
        raise ModelLoadError("precision 'int8' is not available on backend 'torch'; use "
                             "--backend onnxruntime or openvino")
    if precision == "fp16" and device.type != "cuda":
        raise ModelLoadError("precision 'fp16' needs a CUDA device; use 'fp32' or 'bf16' on CPU")
    if precision == "bf16" and device.type == "cuda" and not torch.cuda.is_bf16_supported():
        raise ModelLoadError("precision 'bf16' is not supported by this CUDA device; "
                             "use 'fp16' or 'fp32'")


def _read_json(path: Path) -> dict[str, Any]:
    try:
        document = load_json(read_text(path))
    except (OSError, UnicodeDecodeError) as err:
        raise ModelLoadError(f"model config {path}: cannot read it ({_first_line(err)})") from err
    except DocumentError as err:
        raise ModelLoadError(f"model config {path}: {err.problem}") from err
    if not isinstance(document, dict):
        raise ModelLoadError(f"model config {path}: expected a JSON object")
    return document


def _split_config(document: dict[str, Any], path: Path) -> tuple[dict, dict]:
    """``(model_cfg, preprocess_cfg)`` from a bare model config or an open_clip_config.json."""
    model_cfg = document.get("model_cfg", document)
    preprocess_cfg = document.get("preprocess_cfg", {}) if "model_cfg" in document else {}
    if not isinstance(model_cfg, dict) or not {"embed_dim", "vision_cfg", "text_cfg"} \
            <= set(model_cfg):
        raise ModelLoadError(f"model config {path}: needs 'embed_dim', 'vision_cfg' and "
                             f"'text_cfg' (an open_clip CLIP model config)")
    return model_cfg, preprocess_cfg


def _check_weights_file(path: Path) -> Path:
    if not path.is_file():
        raise ModelLoadError(f"model checkpoint {path} does not exist; check the path given "
                             f"with --checkpoint PATH (node parameter model_checkpoint)")
    return path


def _hub_cached_file(repo_and_file: str) -> str | None:
    """The cached file for an open_clip ``hf_hub`` entry, without touching the network."""
    try:
        from huggingface_hub import hf_hub_download
    except ImportError:
        return None
    repo_id, filename = os.path.split(repo_and_file)
    names = [filename] if filename else ["open_clip_model.safetensors",
                                         "open_clip_pytorch_model.bin"]
    if filename.endswith((".bin", ".pth")):
        names.insert(0, filename[:-4] + ".safetensors")
    for name in names:
        try:
            return hf_hub_download(repo_id=repo_id, filename=name, local_files_only=True)
        except Exception:  # any miss means "not cached"
            continue
    return None


def _url_cached_file(url: str) -> str | None:
    target = Path("~/.cache/clip").expanduser() / os.path.basename(url)
    return str(target) if target.is_file() else None


def _hub_endpoint() -> str:
    try:
        from huggingface_hub import constants
    except ImportError:
        return "https://huggingface.co"
    return str(constants.ENDPOINT)


def _network_reachable(url: str) -> bool:
    """Whether the download host answers within a few seconds (no retries).

    ``HF_HUB_OFFLINE=1`` means no; behind a proxy (``HTTPS_PROXY``/``ALL_PROXY`` set) the
    probe is skipped and the download itself is tried.
    """
    if os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on"):
        return False
    if any(os.environ.get(name) for name in ("HTTPS_PROXY", "https_proxy", "ALL_PROXY",
                                              "all_proxy")):
        return True
    host = urllib.parse.urlparse(url).hostname or "huggingface.co"
    port = urllib.parse.urlparse(url).port or 443
    try:
        with socket.create_connection((host, port), timeout=NETWORK_PROBE_TIMEOUT_S):
            return True
    except OSError:
        return False


def _pretrained_weights(name: str, tag: str) -> tuple[str, dict[str, Any]]:
    """Local path of the weights for ``name``/``tag`` (cache first, download if online).

    Raises:
        ModelLoadError: Unknown tag, or weights neither cached nor downloadable.
    """
    tag_cfg = open_clip_pretrained.get_pretrained_cfg(name, tag)
    if not tag_cfg:
        if Path(tag).is_file():
            return tag, {}
        known = ", ".join(open_clip.list_pretrained_tags_by_model(name)) or "none"
        raise ModelLoadError(f"model {name}: unknown pretrained tag '{tag}' (open_clip knows: "
                             f"{known}); or {HOW_TO_PASS_WEIGHTS}")
    hub, url = tag_cfg.get("hf_hub", ""), tag_cfg.get("url", "")
    cached = (_hub_cached_file(hub) if hub else None) or (_url_cached_file(url) if url else None)
    if cached:
        return cached, tag_cfg
    probe_url = url if url and not hub else _hub_endpoint()
    if not _network_reachable(probe_url):
        raise ModelLoadError(f"model {name}/{tag}: weights are not in the local cache and "
                             f"the network is unreachable; {HOW_TO_PASS_WEIGHTS}")
    try:
        return open_clip_pretrained.download_pretrained(tag_cfg), tag_cfg
    except Exception as err:  # hub/urllib raise many kinds
        raise ModelLoadError(f"model {name}/{tag}: download failed ({_first_line(err)}); "
                             f"{HOW_TO_PASS_WEIGHTS}") from err


class _LoadedModel:
    """What the loader hands the embedder (``weights``: the file the weights came from)."""

    def __init__(self, model: torch.nn.Module, tokenizer: Any, embed_dim: int,
                 weights: Path | None = None):
        self.model = model
        self.tokenizer = tokenizer
        self.embed_dim = embed_dim
        self.weights = weights


def _create(model_name: str, *, device: torch.device, precision: str, random_init: bool,
            **options: Any) -> torch.nn.Module:
    """``open_clip.create_model`` with seeded random init and quiet logging."""
    with _quiet_open_clip(), torch.random.fork_rng(devices=[]):
        if random_init:
            torch.manual_seed(RANDOM_INIT_SEED)
        return open_clip.create_model(model_name, device=device, precision=precision, **options)


def _load_checkpoint(model: torch.nn.Module, path: Path, label: str) -> None:
    try:
        with _quiet_open_clip():
            open_clip.load_checkpoint(model, str(path), strict=True)
    except Exception as err:  # torch/safetensors raise many kinds
        raise ModelLoadError(f"model checkpoint {path} does not fit {label} "
                             f"({_first_line(err)})") from err


def _load_local_dir(spec: ModelSpec, folder: Path, device: torch.device,
                    precision: str) -> _LoadedModel:
    config_path = folder / "open_clip_config.json"
    if not config_path.is_file():
        raise ModelLoadError(f"model folder {folder}: no open_clip_config.json in it")
    model_cfg, _ = _split_config(_read_json(config_path), config_path)
    checkpoint: Path | None
    if spec.checkpoint is not None:
        checkpoint = _check_weights_file(Path(spec.checkpoint))
    else:
        checkpoint = spec.weights_path()
        if checkpoint is None:
            raise ModelLoadError(f"model folder {folder}: no weights file "
                                 f"(open_clip_model.safetensors) in it; {HOW_TO_PASS_WEIGHTS}")
    reference = f"local-dir:{folder}"
    try:
        model = _create(reference, device=device, precision=precision, random_init=True,
                        load_weights=False)
        tokenizer = open_clip.get_tokenizer(reference)
    except ModelLoadError:
        raise
    except Exception as err:  # open_clip raises many kinds
        raise ModelLoadError(f"model folder {folder}: {_first_line(err)}") from err
    _load_checkpoint(model, checkpoint, f"the model config in {folder}")
    return _LoadedModel(model, tokenizer, int(model_cfg["embed_dim"]))


def _load_config_file(spec: ModelSpec, path: Path, device: torch.device,
                      precision: str) -> _LoadedModel:
    if not path.is_file():
        raise ModelLoadError(f"model config {path} does not exist (expected a model-config "
                             f"JSON file or an open_clip local-dir folder)")
    model_cfg, preprocess_cfg = _split_config(_read_json(path), path)
    checkpoint = _check_weights_file(Path(spec.checkpoint)) if spec.checkpoint else None
    with tempfile.TemporaryDirectory(prefix="clip_state_config_") as folder:
        staged = Path(folder) / "open_clip_config.json"
        staged.write_text(json.dumps({"model_cfg": model_cfg, "preprocess_cfg": preprocess_cfg}))
        reference = f"local-dir:{folder}"
        try:
            model = _create(reference, device=device, precision=precision,
                            random_init=checkpoint is None, load_weights=False)
            tokenizer = open_clip.get_tokenizer(reference)
        except Exception as err:  # open_clip raises many kinds
            raise ModelLoadError(f"model config {path}: {_first_line(err)}") from err
    if checkpoint is not None:
        _load_checkpoint(model, checkpoint, f"the model config {path}")
    return _LoadedModel(model, tokenizer, int(model_cfg["embed_dim"]))


def _load_named(spec: ModelSpec, device: torch.device, precision: str) -> _LoadedModel:
    name = spec.name
    model_cfg = open_clip.get_model_config(name)
    if model_cfg is None:
        close = difflib.get_close_matches(name, open_clip.list_models(), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ModelLoadError(f"model '{name}' is not an open_clip architecture{hint}; pass a "
                             f"model config JSON or folder for a custom model")
    options: dict[str, Any] = {}
    tag_cfg: dict[str, Any] = {}
    checkpoint: Path | None
    if spec.checkpoint is not None:
        local_weights = _check_weights_file(Path(spec.checkpoint))
        checkpoint = local_weights
        if spec.local_copy_of_tag():
            tag_cfg = _local_copy_tag_cfg(name, str(spec.pretrained), local_weights)
    elif spec.pretrained:
        weights, tag_cfg = _pretrained_weights(name, spec.pretrained)
        checkpoint = Path(weights)
    else:
        checkpoint = None
    if tag_cfg.get("quick_gelu") and not model_cfg.get("quick_gelu"):
        options["force_quick_gelu"] = True
    preprocess = {key: tag_cfg[key] for key in ("mean", "std", "interpolation",
                                                "resize_mode", "fill_color")
                  if key in tag_cfg}
    if preprocess:
        options["force_preprocess_cfg"] = preprocess
    try:
        model = _create(name, device=device, precision=precision,
                        random_init=checkpoint is None, pretrained=None, **options)
        tokenizer = open_clip.get_tokenizer(name)
    except Exception as err:  # open_clip raises many kinds
        raise ModelLoadError(f"model '{name}': {_first_line(err)}") from err
    if checkpoint is not None:
        _load_checkpoint(model, checkpoint, f"architecture {name}")
    return _LoadedModel(model, tokenizer, int(model_cfg["embed_dim"]), checkpoint)


def _local_copy_tag_cfg(name: str, tag: str, checkpoint: Path) -> dict[str, Any]:
    """The open_clip settings of ``name``/``tag`` for a local copy of its weights.

    Raises:
        ModelLoadError: open_clip knows no such tag for ``name``.
    """
    tag_cfg = open_clip_pretrained.get_pretrained_cfg(name, tag)
    if not tag_cfg:
        known = ", ".join(open_clip.list_pretrained_tags_by_model(name)) or "none"
        raise ModelLoadError(
            f"model checkpoint {checkpoint}: given as a copy of {name}/{tag}, but open_clip "
            f"knows no tag '{tag}' for {name} (it knows: {known}); set the pretrained tag to "
            "none (--pretrained none, node parameter model_pretrained:=none) for weights that "
            "are not a pretrained tag's")
    return dict(tag_cfg)


def _model_ref(spec: ModelSpec, loaded: _LoadedModel) -> ModelRef:
    """``spec.model_ref()``, plus the fingerprint of the file a named tag resolved to."""
    reference = spec.model_ref()
    named_tag = spec.pretrained and spec.checkpoint is None and spec.config is None
    if named_tag and loaded.weights is not None and loaded.weights.is_file():
        return ModelRef(reference.name, reference.pretrained, None,
                        weights_fingerprint(loaded.weights))
    return reference


def load_model(spec: ModelSpec, *, device: torch.device, precision: str) -> _LoadedModel:
    """Create the open_clip model, tokenizer and embedding size ``spec`` names.

    Raises:
        ModelLoadError: One line naming the model, tag or file and what to do.
    """
    if spec.config is not None:
        config = Path(spec.config)
        if config.is_dir():
            return _load_local_dir(spec, config, device, precision)
        return _load_config_file(spec, config, device, precision)
    return _load_named(spec, device, precision)


def _device_for_backend(device: str, backend: str) -> torch.device:
    """The torch device; exported backends run on the CPU (``auto`` resolves to it).

    Raises:
        ModelLoadError: ``cuda`` asked for with an exported backend.
    """
    if backend in ("onnxruntime", "openvino"):
        if device == "cuda":
            raise ModelLoadError(f"backend '{backend}' runs on the CPU; use --device cpu (or "
                                 f"auto), or --backend torch for CUDA")
        return resolve_device("cpu")
    return resolve_device(device)


def release_freed_memory() -> None:
    """Collect garbage and hand freed heap pages back to the OS (glibc ``malloc_trim``)."""
    gc.collect()
    with contextlib.suppress(OSError, AttributeError):
        ctypes.CDLL("libc.so.6").malloc_trim(0)


class ClipEmbedder(IdentifiedEncoder):
    """L2-normalised CLIP embeddings of RGB frames and prompts, as ``float32`` NumPy arrays.

    Args:
        spec: Which model to load (see the module docstring for the forms).
        device: ``auto`` (CUDA when available, else CPU), ``cpu`` or ``cuda``.
        precision: ``fp32``, ``fp16`` (CUDA only), ``bf16`` or ``int8`` (exported backends),
            or ``auto`` (the fastest this CPU runs natively that passes the parity check;
            torch: fp32). Outputs are ``float32`` whatever the precision.
        backend: ``torch`` (default), ``onnxruntime``, ``openvino`` or ``auto`` (the fastest
            installed one that passes the parity check, see ``core/encoders/``). Only the image
            tower changes backend; text embeddings stay on torch fp32. An exported backend
            runs on the CPU and falls back to fp32 (one ``EncoderFallbackWarning``)
            when it cannot load or fails parity.
        threads: Encoder threads (torch ``set_num_threads``, ONNX Runtime intra-op threads,
            OpenVINO ``INFERENCE_NUM_THREADS``); ``None``: half the cores, at least one.
        cache_dir: Root of the export cache (``None``: ``CLIP_STATE_CACHE_DIR`` or
            ``$XDG_CACHE_HOME/clip_state_recognition/encoders``).
        parity_recognizers: Recognizers whose decisions judge an exported backend's parity
            check (empty: the embedding cosine judges it).
        check_frames: RGB frames like the ones the embedder will see, for the parity check
            (beside its synthetic probe frames).
        keep_image_tower: Keep torch's image tower after an exported backend was chosen
            (``False``: drop it and return its memory, as the node does; ViT-B-32 on ONNX
            Runtime: 1984 MB resident before, 1472 MB after, the torch node 1400 MB).

    Raises:
        ModelLoadError: The model or its weights cannot be had, or device/precision are not
            supported; the message is one line.

    Text embeddings are cached in the embedder (hence per model and weights) by prompt, so
    building many recognizers that share prompts encodes each prompt once.
    """

    def __init__(self, spec: ModelSpec, *, device: str = "auto", precision: str = "fp32",
                 backend: str = "torch", threads: int | None = None,
                 cache_dir: str | Path | None = None,
                 parity_recognizers: Sequence[Recognizer] = (),
                 check_frames: Sequence[np.ndarray] = (), keep_image_tower: bool = True):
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
        # An open_clip CLIP (an untyped library): torch.nn.Module's type does not know its
        # encode_image, encode_text or logit_scale.
        self._model: Any = cast(Any, loaded.model.eval())
        self._tokenizer = loaded.tokenizer
        self._identity = EncoderIdentity(
            model_ref=_model_ref(spec, loaded), embedding_dim=loaded.embed_dim,
            logit_scale=float(self._model.logit_scale.detach().exp().float().cpu().item()),
            preprocess=PreprocessConfig.from_open_clip(
                open_clip.get_model_preprocess_cfg(self._model)),
            device=self._device.type)
        self._texts = TextEmbeddingCache(self._encode_texts,
                                         embedding_dim=self._identity.embedding_dim,
                                         batch_size=TEXT_BATCH)
        if backend == "torch":
            dtype = {"fp16": torch.float16, "bf16": torch.bfloat16}.get(precision,
                                                                        torch.float32)
            self._choice = EncoderChoice(
                TorchImageEncoder(self._model, device=self._device, dtype=dtype), "torch",
                precision, self._threads)
        else:
            self._choice = select_image_encoder(
                model=self._model, spec=spec, preprocess=self._identity.preprocess,
                backend=backend, precision=precision, threads=self._threads,
                cache_dir=cache_dir, check_frames=check_frames,
                scorer=RecognizerBank.build(parity_recognizers, self) if parity_recognizers
                else None)
        self._encoder: ImageEncoder = self._choice.encoder
        self._precision = self._choice.precision
        if not keep_image_tower and self._choice.backend != "torch":
            self._model.visual = None  # the exported tower encodes images; text stays on torch
            release_freed_memory()

    @property
    def model(self) -> Any:
        """The underlying open_clip model (a ``torch.nn.Module`` in eval mode), for tools that
        need torch (its ``visual`` is ``None`` when built with ``keep_image_tower=False`` and
        an exported backend runs)."""
        return self._model

    @property
    def spec(self) -> ModelSpec:
        """The spec the model was loaded from."""
        return self._spec

    @property
    def device(self) -> str:
        """The torch device the model runs on (``cpu`` or ``cuda``)."""
        return self._device.type

    @property
    def precision(self) -> str:
        """The precision the image encoder runs at (``fp32`` after a fallback)."""
        return self._precision

    @property
    def backend(self) -> str:
        """The image encoder's backend (``torch`` after a fallback; ``auto`` resolved)."""
        return self._choice.backend

    @property
    def threads(self) -> int:
        """The threads the encoder runs with."""
        return self._threads

    @property
    def encoder_choice(self) -> EncoderChoice:
        """How the image encoder was chosen: parity, fallback reason, ``auto``'s timings."""
        return self._choice

    @property
    def prompts_encoded(self) -> int:
        """How many prompts the text encoder has run on (cache hits not counted)."""
        return self._texts.prompts_encoded

    def _normalised(self, features: torch.Tensor) -> np.ndarray:
        values = features.float()
        values = values / values.norm(dim=-1, keepdim=True).clamp_min(1e-12)
        return values.cpu().numpy().astype(np.float32, copy=False)

    def embed_images(self, images: Sequence[np.ndarray]) -> np.ndarray:
        """Embed frames in one forward pass.

        Args:
            images: HxWx3 ``uint8`` RGB arrays, any sizes.

        Returns:
            ``(B, D)`` ``float32``, each row L2-normalised.

        Raises:
            ImageDecodeError: An image is not an HxWx3 ``uint8`` array.
        """
        if len(images) == 0:
            return np.zeros((0, self._identity.embedding_dim), dtype=np.float32)
        features = self._encoder.encode(preprocess_batch(images, self._identity.preprocess))
        return self._normalised(torch.from_numpy(features))

    def embed_image(self, image: np.ndarray) -> np.ndarray:
        """Embed one frame: ``(D,)`` ``float32``, L2-normalised."""
        return self.embed_images([image])[0]

    def embed_texts(self, prompts: Sequence[str]) -> np.ndarray:
        """Embed prompts, encoding only those not seen before by this embedder.

        Args:
            prompts: Prompt strings (longer ones are truncated to the model's context).

        Returns:
            ``(N, D)`` ``float32``, each row L2-normalised, in the order given.
        """
        return self._texts.embed(prompts)

    def _encode_texts(self, prompts: list[str]) -> np.ndarray:
        tokens = self._tokenizer(prompts).to(self._device)
        with torch.inference_mode():
            features = self._model.encode_text(tokens)
        return self._normalised(features)

    def __repr__(self) -> str:
        return (f"ClipEmbedder({self._identity.model_ref.describe()}, device={self.device}, "
                f"backend={self.backend}, precision={self._precision}, "
                f"threads={self._threads})")
