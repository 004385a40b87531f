"""Loading an open_clip model, its tokenizer and its identity from a ``ModelSpec``.

Weights come from a ``config`` folder (an open_clip ``local-dir``); a ``config`` JSON file
plus ``checkpoint`` (else random init); a ``checkpoint`` for the architecture ``name`` (with
``pretrained``: a local copy of that tag's weights, built as the tag needs); ``name`` +
``pretrained`` from the local cache, downloaded only when missing and the network answers; or,
without ``pretrained``, a seeded random init (every process gets the same weights).
"""

from __future__ import annotations

import contextlib
import difflib
import json
import logging
import os
import socket
import tempfile
import urllib.parse
from collections.abc import Iterator
from dataclasses import dataclass
from pathlib import Path
from typing import TypedDict

import open_clip
import torch
from open_clip import pretrained as open_clip_pretrained

from clip_state_recognition.core.clip_model import ClipModel, ClipTokenizer
from clip_state_recognition.core.model_spec import ModelRef, ModelSpec
from clip_state_recognition.core.safe_documents import (JsonValue, first_line, json_number,
                                                        load_json, read_text)
from clip_state_recognition.core.weights_fingerprint import weights_fingerprint
from clip_state_recognition.errors import DocumentError, ModelLoadError

DEVICES = ("auto", "cpu", "cuda")
PRECISIONS = ("fp32", "fp16", "bf16", "int8")
RANDOM_INIT_SEED = 0
NETWORK_PROBE_TIMEOUT_S = 3.0
HOW_TO_PASS_WEIGHTS = ("pass a local weights file with --checkpoint PATH (node parameter "
                       "model_checkpoint)")


@contextlib.contextmanager
def _quiet_open_clip() -> Iterator[None]:
    logger = logging.getLogger("open_clip")
    previous = logger.level
    logger.setLevel(logging.ERROR)
    try:
        yield
    finally:
        logger.setLevel(previous)


def resolve_device(device: str) -> torch.device:
    """Turn ``auto``/``cpu``/``cuda`` into a torch device (``auto``: CUDA when available)."""
    if device not in DEVICES:
        raise ModelLoadError(f"device '{device}' is not one of {DEVICES}")
    if device == "auto":
        device = "cuda" if torch.cuda.is_available() else "cpu"
    if device == "cuda" and not torch.cuda.is_available():
        raise ModelLoadError("device 'cuda' requested but torch sees no CUDA device; "
                             "use device 'cpu' or 'auto'")
    return torch.device(device)


def check_precision(precision: str, device: torch.device) -> None:
    """Refuse precisions torch cannot run on the device (fp16 needs CUDA: no silent fallback)."""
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


def _read_json(path: Path) -> dict[str, JsonValue]:
    try:
        document = load_json(read_text(path))
    except (OSError, UnicodeDecodeError) as err:
        raise ModelLoadError(f"model config {path}: cannot read it ({first_line(err)})") from err
    except DocumentError as err:
        raise ModelLoadError(f"model config {path}: {err.problem}") from err
    if not isinstance(document, dict):
        raise ModelLoadError(f"model config {path}: expected a JSON object")
    return document


def _split_config(document: dict[str, JsonValue], path: Path
                  ) -> tuple[dict[str, JsonValue], JsonValue]:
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
    """Whether the download host answers (``HF_HUB_OFFLINE``: no; behind a proxy: yes)."""
    if os.environ.get("HF_HUB_OFFLINE", "").lower() in ("1", "true", "yes", "on"):
        return False
    if any(os.environ.get(name) for name in ("HTTPS_PROXY", "https_proxy", "ALL_PROXY",
                                              "all_proxy")):
        return True
    parsed = urllib.parse.urlparse(url)
    try:
        with socket.create_connection((parsed.hostname or "huggingface.co", parsed.port or 443),
                                      timeout=NETWORK_PROBE_TIMEOUT_S):
            return True
    except OSError:
        return False


class PretrainedConfig(TypedDict, total=False):
    """The settings open_clip records for a pretrained tag (those read here)."""

    hf_hub: str
    url: str
    quick_gelu: bool
    mean: tuple[float, float, float]
    std: tuple[float, float, float]
    interpolation: str
    resize_mode: str
    fill_color: int


PREPROCESS_KEYS = ("mean", "std", "interpolation", "resize_mode", "fill_color")


def _pretrained_weights(name: str, tag: str) -> tuple[str, PretrainedConfig]:
    """Local path of the weights for ``name``/``tag`` (cache first, download if online)."""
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
        raise ModelLoadError(f"model {name}/{tag}: download failed ({first_line(err)}); "
                             f"{HOW_TO_PASS_WEIGHTS}") from err


@dataclass
class LoadedModel:
    """What the loader hands the embedder (``weights``: the file the weights came from)."""

    model: ClipModel
    tokenizer: ClipTokenizer
    embed_dim: int
    weights: Path | None = None


def _create(model_name: str, label: str, *, device: torch.device, precision: str,
            random_init: bool, **options: object) -> tuple[ClipModel, ClipTokenizer]:
    """The model (seeded when randomly initialised) and tokenizer open_clip makes."""
    try:
        with _quiet_open_clip(), torch.random.fork_rng(devices=[]):
            if random_init:
                torch.manual_seed(RANDOM_INIT_SEED)
            model = open_clip.create_model(model_name, device=device, precision=precision,
                                           **options)
        return model, open_clip.get_tokenizer(model_name)
    except Exception as err:  # open_clip raises many kinds
        raise ModelLoadError(f"{label}: {first_line(err)}") from err


def _load_checkpoint(model: ClipModel, path: Path, label: str) -> None:
    try:
        with _quiet_open_clip():
            open_clip.load_checkpoint(model, str(path), strict=True)
    except Exception as err:  # torch/safetensors raise many kinds
        raise ModelLoadError(f"model checkpoint {path} does not fit {label} "
                             f"({first_line(err)})") from err


def _load_local_dir(spec: ModelSpec, folder: Path, device: torch.device,
                    precision: str) -> LoadedModel:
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
    model, tokenizer = _create(f"local-dir:{folder}", f"model folder {folder}", device=device,
                               precision=precision, random_init=True, load_weights=False)
    _load_checkpoint(model, checkpoint, f"the model config in {folder}")
    return LoadedModel(model, tokenizer, int(json_number(model_cfg["embed_dim"])))


def _load_config_file(spec: ModelSpec, path: Path, device: torch.device,
                      precision: str) -> LoadedModel:
    if not path.is_file():
        raise ModelLoadError(f"model config {path} does not exist (expected a model-config "
                             f"JSON file or an open_clip local-dir folder)")
    model_cfg, preprocess_cfg = _split_config(_read_json(path), path)
    checkpoint = _check_weights_file(Path(spec.checkpoint)) if spec.checkpoint else None
    with tempfile.TemporaryDirectory(prefix="clip_state_config_") as folder:
        staged = Path(folder) / "open_clip_config.json"
        staged.write_text(json.dumps({"model_cfg": model_cfg, "preprocess_cfg": preprocess_cfg}))
        model, tokenizer = _create(f"local-dir:{folder}", f"model config {path}",
                                   device=device, precision=precision,
                                   random_init=checkpoint is None, load_weights=False)
    if checkpoint is not None:
        _load_checkpoint(model, checkpoint, f"the model config {path}")
    return LoadedModel(model, tokenizer, int(json_number(model_cfg["embed_dim"])))


def _load_named(spec: ModelSpec, device: torch.device, precision: str) -> LoadedModel:
    name = spec.name
    model_cfg = open_clip.get_model_config(name)
    if model_cfg is None:
        close = difflib.get_close_matches(name, open_clip.list_models(), n=3)
        hint = f" (did you mean {', '.join(close)}?)" if close else ""
        raise ModelLoadError(f"model '{name}' is not an open_clip architecture{hint}; pass a "
                             f"model config JSON or folder for a custom model")
    options: dict[str, object] = {}
    tag_cfg: PretrainedConfig = {}
    checkpoint: Path | None = None
    if spec.checkpoint is not None:
        checkpoint = _check_weights_file(Path(spec.checkpoint))
        if spec.local_copy_of_tag():
            tag_cfg = _local_copy_tag_cfg(name, str(spec.pretrained), checkpoint)
    elif spec.pretrained:
        weights, tag_cfg = _pretrained_weights(name, spec.pretrained)
        checkpoint = Path(weights)
    if tag_cfg.get("quick_gelu") and not model_cfg.get("quick_gelu"):
        options["force_quick_gelu"] = True
    preprocess = {key: tag_cfg.get(key) for key in PREPROCESS_KEYS if key in tag_cfg}
    if preprocess:
        options["force_preprocess_cfg"] = preprocess
    model, tokenizer = _create(name, f"model '{name}'", device=device, precision=precision,
                               random_init=checkpoint is None, pretrained=None, **options)
    if checkpoint is not None:
        _load_checkpoint(model, checkpoint, f"architecture {name}")
    return LoadedModel(model, tokenizer, int(model_cfg["embed_dim"]), checkpoint)


def _local_copy_tag_cfg(name: str, tag: str, checkpoint: Path) -> PretrainedConfig:
    """The open_clip settings of ``name``/``tag`` for a local copy of its weights."""
    tag_cfg = open_clip_pretrained.get_pretrained_cfg(name, tag)
    if not tag_cfg:
        known = ", ".join(open_clip.list_pretrained_tags_by_model(name)) or "none"
        raise ModelLoadError(
            f"model checkpoint {checkpoint}: given as a copy of {name}/{tag}, but open_clip "
            f"knows no tag '{tag}' for {name} (it knows: {known}); set the pretrained tag to "
            "none (--pretrained none, node parameter model_pretrained:=none) for weights that "
            "are not a pretrained tag's")
    return PretrainedConfig(**tag_cfg)


def model_ref_of(spec: ModelSpec, loaded: LoadedModel) -> ModelRef:
    """``spec.model_ref()``, plus the fingerprint of the file a named tag resolved to."""
    reference = spec.model_ref()
    named_tag = spec.pretrained and spec.checkpoint is None and spec.config is None
    if named_tag and loaded.weights is not None and loaded.weights.is_file():
        return ModelRef(reference.name, reference.pretrained, None,
                        weights_fingerprint(loaded.weights))
    return reference


def load_model(spec: ModelSpec, *, device: torch.device, precision: str) -> LoadedModel:
    """Create the open_clip model, tokenizer and embedding size ``spec`` names."""
    if spec.config is not None:
        config = Path(spec.config)
        if config.is_dir():
            return _load_local_dir(spec, config, device, precision)
        return _load_config_file(spec, config, device, precision)
    return _load_named(spec, device, precision)
