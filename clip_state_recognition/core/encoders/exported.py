"""The exported image tower on ONNX Runtime or OpenVINO, and the torch-free bundle of it.

A bundle (``clip-state export --bundle DIR``) holds ``bundle.json`` (format, model identity and
:class:`ModelRef`, embedding size, preprocessing, each encoder's parity at export), the image
tower ``image_fp32.onnx`` / ``image_int8.onnx``, and ``text_embeddings.npz`` (``prompts`` and
their L2-normalised ``embeddings``).
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from types import ModuleType

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.embedders import EncoderIdentity, LocalEncoder, unit_rows
from clip_state_recognition.core.encoders import INPUT_NAME, ImageEncoder, default_threads
from clip_state_recognition.core.encoders.encoder_cache import EncoderCache
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.preprocess import PreprocessConfig, preprocess_batch
from clip_state_recognition.core.safe_documents import (JsonValue, json_number, load_json,
                                                        load_npz, one_line, read_text, shorten)
from clip_state_recognition.core.text_cache import TextEmbeddingCache
from clip_state_recognition.errors import DocumentError, ModelLoadError


def _runtime(name: str) -> ModuleType:
    try:
        return importlib.import_module(name)
    except ImportError as err:
        raise ModelLoadError(f"backend '{name}' is not installed (pip install -r "
                             "requirements.txt); or use --backend torch") from err


class OnnxRuntimeImageEncoder:
    """An ``onnxruntime.InferenceSession`` over an ONNX tower file, its threads not spinning."""

    backend = "onnxruntime"

    def __init__(self, model_path: Path, *, threads: int):
        onnxruntime = _runtime("onnxruntime")
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = threads
        options.inter_op_num_threads = 1
        options.execution_mode = onnxruntime.ExecutionMode.ORT_SEQUENTIAL
        options.add_session_config_entry("session.intra_op.allow_spinning", "0")
        options.log_severity_level = 3
        try:
            self._session = onnxruntime.InferenceSession(
                str(model_path), options, providers=["CPUExecutionProvider"])
        except Exception as err:  # onnxruntime raises its own kinds
            raise ModelLoadError(f"onnxruntime cannot load {model_path} ({err}); delete the "
                                 f"file to re-export it, or use --backend torch") from err
        self.threads = threads

    def encode(self, pixels: NDArray[np.float32]) -> NDArray[np.float32]:
        (features,) = self._session.run(None, {INPUT_NAME: np.ascontiguousarray(pixels)})
        return np.asarray(features, dtype=np.float32)


PRECISION_HINTS = {"fp32": "f32", "bf16": "bf16"}


def cpu_supports_bf16() -> bool:
    """Whether OpenVINO's CPU plugin reports native bf16 (AVX-512 BF16 or AMX)."""
    core = _runtime("openvino").Core()
    return "BF16" in core.get_property("CPU", "OPTIMIZATION_CAPABILITIES")


def ensure_ir(cache: EncoderCache, onnx_path: Path, precision: str) -> Path:
    """The cached OpenVINO IR converted from ``onnx_path``, converted now if missing."""
    target = cache.openvino_ir("fp32")
    if target.is_file() and target.with_suffix(".bin").is_file():
        return target
    openvino = _runtime("openvino")
    with cache.exporting(target.parent, target.parent.name) as staged_folder:
        staged_folder.mkdir()
        try:
            model = openvino.convert_model(str(onnx_path))
            openvino.save_model(model, str(staged_folder / target.name), compress_to_fp16=False)
        except Exception as err:  # OpenVINO raises its own kinds
            raise ModelLoadError(f"OpenVINO cannot convert {onnx_path} ({err}); delete it to "
                                 f"re-export, or use --backend onnxruntime") from err
    return target


class OpenVinoImageEncoder:
    """A compiled OpenVINO model over an IR (or ONNX) file, cached in ``blob_cache`` if given."""

    backend = "openvino"

    def __init__(self, ir_path: Path, *, precision: str, threads: int, blob_cache: Path | None):
        openvino = _runtime("openvino")
        if precision not in PRECISION_HINTS:
            raise ModelLoadError(f"backend 'openvino' has no precision '{precision}' "
                                 f"(one of {tuple(PRECISION_HINTS)})")
        if precision == "bf16" and not cpu_supports_bf16():
            raise ModelLoadError("precision 'bf16' on backend 'openvino' needs a CPU with bf16 "
                                 "(AVX-512 BF16 or AMX); use --precision fp32, or --backend "
                                 "onnxruntime --precision int8")
        config: dict[str, str | int] = {"INFERENCE_PRECISION_HINT": PRECISION_HINTS[precision],
                                  "INFERENCE_NUM_THREADS": threads,
                                  "PERFORMANCE_HINT": "LATENCY", "NUM_STREAMS": 1}
        core = openvino.Core()
        if blob_cache is not None:
            blob_cache.mkdir(parents=True, exist_ok=True)
            core.set_property({"CACHE_DIR": str(blob_cache)})
        try:
            self._compiled = core.compile_model(str(ir_path), "CPU", config)
        except Exception as err:  # OpenVINO raises its own kinds
            raise ModelLoadError(f"OpenVINO cannot compile {ir_path} ({err}); delete the "
                                 f"folder to re-convert, or use --backend torch") from err
        self._request = self._compiled.create_infer_request()
        self._output = self._compiled.output(0)
        self.threads = threads

    def encode(self, pixels: NDArray[np.float32]) -> NDArray[np.float32]:
        result = self._request.infer({0: np.ascontiguousarray(pixels)})
        return np.array(result[self._output], dtype=np.float32)


BUNDLE_FORMAT = 1
MANIFEST = "bundle.json"
TEXT_EMBEDDINGS = "text_embeddings.npz"
BUNDLE_BACKENDS = ("onnxruntime", "openvino")
BUNDLE_PRECISIONS = {"onnxruntime": ("fp32", "int8"), "openvino": ("fp32", "bf16")}


def image_file_for(precision: str) -> str:
    """The bundle's image-tower file for a precision (bf16 runs the fp32 graph)."""
    return "image_int8.onnx" if precision == "int8" else "image_fp32.onnx"


def read_manifest(folder: Path) -> dict[str, JsonValue]:
    """``bundle.json`` of ``folder`` (``ModelLoadError`` if unreadable or of another format)."""
    path = Path(folder) / MANIFEST
    try:
        manifest = load_json(read_text(path))
    except (OSError, UnicodeDecodeError) as err:
        raise ModelLoadError(f"encoder bundle {folder}: no readable {MANIFEST} "
                             f"({one_line(str(err))}); make it with 'clip-state export "
                             f"--bundle {folder} --recognizers ...'") from err
    except DocumentError as err:
        raise ModelLoadError(f"encoder bundle {path}: {err.problem}; re-export the "
                             "bundle") from err
    if not isinstance(manifest, dict):
        raise ModelLoadError(f"encoder bundle {path}: holds {shorten(manifest)}, not a JSON "
                             "object; re-export the bundle")
    if manifest.get("format") != BUNDLE_FORMAT:
        raise ModelLoadError(f"encoder bundle {path}: format {shorten(manifest.get('format'))} "
                             f"is not {BUNDLE_FORMAT}; re-export it with this version")
    return manifest


def _text(value: object) -> str:
    if not isinstance(value, str):
        raise TypeError(f"expected a string, got {shorten(value)}")
    return value


def _optional_text(value: object) -> str | None:
    return None if value is None else _text(value)


def _leading(value: JsonValue, count: int) -> list[JsonValue]:
    if not isinstance(value, list):
        raise TypeError(f"expected a list, got {shorten(value)}")
    if len(value) < count:
        raise IndexError(f"expected at least {count} items, got {len(value)}")
    return value[:count]


def _object(value: JsonValue) -> dict[str, JsonValue]:
    if not isinstance(value, dict):
        raise TypeError(f"expected a JSON object, got {shorten(value)}")
    return dict(value)


def _finite(value: object) -> float:
    number = float(json_number(value))
    if not np.isfinite(number):
        raise ValueError(f"expected a finite number, got {number}")
    return number


def manifest_identity(manifest: Mapping[str, JsonValue], path: Path
                      ) -> tuple[EncoderIdentity, str]:
    """The :class:`EncoderIdentity` and model identity a ``bundle.json`` records."""
    def read[Value](name: str, parse: Callable[[], Value]) -> Value:
        try:
            return parse()
        except (KeyError, TypeError, ValueError, AttributeError, IndexError,
                OverflowError) as err:
            raise ModelLoadError(f"encoder bundle {path}: field '{name}' is missing or malformed "
                                 f"({one_line(str(err), 120)}); re-export the bundle") from err

    ref = read("model_ref", lambda: _object(manifest["model_ref"]))
    pre = read("preprocess", lambda: _object(manifest["preprocess"]))
    model_ref = read("model_ref", lambda: ModelRef(
        _text(ref["name"]), _optional_text(ref.get("pretrained")),
        _optional_text(ref.get("checkpoint_sha256")), _optional_text(ref.get("weights_sha256"))))
    def preprocess_config() -> PreprocessConfig:
        height, width = (int(json_number(item)) for item in _leading(pre["size"], 2))
        mean = [float(json_number(item)) for item in _leading(pre["mean"], 3)]
        std = [float(json_number(item)) for item in _leading(pre["std"], 3)]
        return PreprocessConfig(
            size=(height, width), mean=(mean[0], mean[1], mean[2]), std=(std[0], std[1], std[2]),
            interpolation=_text(pre["interpolation"]), resize_mode=_text(pre["resize_mode"]),
            fill_color=int(json_number(pre["fill_color"])))

    identity = EncoderIdentity(
        model_ref=model_ref, preprocess=read("preprocess", preprocess_config), device="cpu",
        embedding_dim=read("embedding_dim", lambda: _positive(manifest["embedding_dim"])),
        logit_scale=read("logit_scale", lambda: _finite(manifest["logit_scale"])))
    return identity, read("identity", lambda: _text(manifest["identity"]))


def _positive(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"expected a positive integer, got {shorten(value)}")
    return value


def text_embeddings(path: Path, embedding_dim: int) -> dict[str, NDArray[np.float32]]:
    """The prompt -> embedding rows of a bundle's ``text_embeddings.npz``."""
    try:
        stored = load_npz(path)
        if stored["prompts"].ndim != 1 or stored["prompts"].dtype.kind != "U":
            raise ValueError("prompts must be a vector of strings")
        prompts = [str(item) for item in stored["prompts"]]
        embeddings = stored["embeddings"]
        if embeddings.dtype.kind not in "fiu":
            raise ValueError(f"embeddings of dtype {embeddings.dtype}, not real numbers")
        with np.errstate(over="ignore"):
            embeddings = embeddings.astype(np.float32)
        if not np.all(np.isfinite(embeddings)):
            raise ValueError("embeddings hold NaN or infinity")
    except (OSError, KeyError, ValueError, TypeError, DocumentError) as err:
        raise ModelLoadError(f"encoder bundle {path}: cannot read the text embeddings "
                             f"({one_line(str(err), 120)}); re-export the bundle") from err
    if embeddings.shape != (len(prompts), embedding_dim):
        raise ModelLoadError(f"encoder bundle {path}: {embeddings.shape} embeddings for "
                             f"{len(prompts)} prompts of size {embedding_dim}")
    return dict(zip(prompts, embeddings))


class BundleEmbedder(LocalEncoder):
    """Embeddings from an encoder bundle, without torch (``encode_missing``: for other prompts)."""

    def __init__(self, folder: str | Path, *, backend: str = "onnxruntime",
                 precision: str = "fp32", threads: int | None = None,
                 encode_missing: Callable[[list[str]], NDArray[np.float32]] | None = None):
        self._folder = Path(folder)
        self._encodes_new_prompts = encode_missing is not None
        manifest = read_manifest(self._folder)
        if backend not in BUNDLE_BACKENDS or precision not in BUNDLE_PRECISIONS[backend]:
            raise ModelLoadError(f"encoder bundle {folder}: backend {backend} precision "
                                 f"{precision} is not one of {BUNDLE_PRECISIONS}")
        image_file = self._folder / image_file_for(precision)
        if not image_file.is_file():
            raise ModelLoadError(f"encoder bundle {folder}: no {image_file.name}; re-export "
                                 f"with --precisions {precision}")
        self._threads = threads if threads is not None else default_threads()
        self._encoder: ImageEncoder
        if backend == "onnxruntime":
            self._encoder = OnnxRuntimeImageEncoder(image_file, threads=self._threads)
        else:
            self._encoder = OpenVinoImageEncoder(image_file, precision=precision,
                                                 threads=self._threads, blob_cache=None)
        self._backend, self._precision = backend, precision
        self._identity, self._model_identity = manifest_identity(manifest, self._folder / MANIFEST)
        self._texts = TextEmbeddingCache(encode_missing or self._refuse_new_prompts,
                                         embedding_dim=self._identity.embedding_dim,
                                         rows=text_embeddings(self._folder / TEXT_EMBEDDINGS,
                                                              self._identity.embedding_dim))

    @property
    def identity(self) -> str:
        """The model identity the bundle was exported from."""
        return self._model_identity

    @property
    def prompts(self) -> tuple[str, ...]:
        """The prompts whose embeddings the bundle holds (and any encoded since)."""
        return self._texts.prompts

    @property
    def encodes_new_prompts(self) -> bool:
        """Whether a prompt the bundle lacks is encoded rather than refused."""
        return self._encodes_new_prompts

    @property
    def prompts_encoded(self) -> int | None:
        """Prompts encoded since loading (``None`` when new prompts are refused)."""
        return self._texts.prompts_encoded if self._encodes_new_prompts else None

    def _embed_images(self, images: Sequence[NDArray[np.uint8]]) -> NDArray[np.float32]:
        return unit_rows(self._encoder.encode(preprocess_batch(images, self._identity.preprocess)))

    def _refuse_new_prompts(self, missing: list[str]) -> NDArray[np.float32]:
        raise ModelLoadError(
            f"encoder bundle {self._folder}: {len(missing)} prompt(s) not in it, e.g. "
            f"'{missing[0]}'; re-export the bundle with these recognizers on a machine "
            f"with torch ('clip-state export --bundle {self._folder} --recognizers ...')")

    def __repr__(self) -> str:
        return (f"BundleEmbedder({self._folder}, {self._identity.model_ref.describe()}, "
                f"backend={self._backend}, precision={self._precision}, "
                f"threads={self._threads})")
