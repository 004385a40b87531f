"""A torch-free encoder bundle: the exported image tower plus the recognizers' text embeddings.

A robot that only recognises the states of a fixed set of recognizers needs no text tower:
``clip-state export --bundle DIR --recognizers ...`` (on a machine with torch) writes

* ``bundle.json``: format, the model's identity and :class:`ModelRef`, the embedding size,
  the preprocessing, and the parity each image encoder reached at export;
* ``image_fp32.onnx`` / ``image_int8.onnx``: the image tower;
* ``text_embeddings.npz``: ``prompts`` and their L2-normalised ``embeddings``.

:class:`BundleEmbedder` runs it with only ONNX Runtime or OpenVINO, NumPy and OpenCV; this
module imports neither torch nor open_clip. A recognizer whose prompts are not in the bundle
cannot be built from it: re-export the bundle where torch is installed.
"""

from __future__ import annotations

from collections.abc import Callable, Mapping, Sequence
from pathlib import Path
from typing import TypeVar

import numpy as np
from numpy.typing import NDArray

from clip_state_recognition.core.embedders import unit_rows
from clip_state_recognition.core.encoder_identity import EncoderIdentity, IdentifiedEncoder
from clip_state_recognition.core.encoders import ImageEncoder, default_threads
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.preprocess import PreprocessConfig, preprocess_batch
from clip_state_recognition.core.safe_documents import (
    JsonValue,
    json_number,
    load_json,
    load_npz,
    one_line,
    read_text,
    shorten,
)
from clip_state_recognition.core.text_cache import TextEmbeddingCache
from clip_state_recognition.errors import DocumentError, ModelLoadError

_Value = TypeVar("_Value")

BUNDLE_FORMAT = 1
MANIFEST = "bundle.json"
TEXT_EMBEDDINGS = "text_embeddings.npz"
BUNDLE_BACKENDS = ("onnxruntime", "openvino")
BUNDLE_PRECISIONS = {"onnxruntime": ("fp32", "int8"), "openvino": ("fp32", "bf16")}


def image_file_for(precision: str) -> str:
    """The bundle's image-tower file for a precision (bf16 runs the fp32 graph)."""
    return "image_int8.onnx" if precision == "int8" else "image_fp32.onnx"


def read_manifest(folder: Path) -> dict[str, JsonValue]:
    """``bundle.json`` of ``folder``.

    Raises:
        ModelLoadError: Missing, unreadable or of another format.
    """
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
    """The first ``count`` items of a JSON list (a ``TypeError`` or ``IndexError`` else)."""
    if not isinstance(value, list):
        raise TypeError(f"expected a list, got {shorten(value)}")
    if len(value) < count:
        raise IndexError(f"expected at least {count} items, got {len(value)}")
    return value[:count]


def _object(value: JsonValue) -> dict[str, JsonValue]:
    """A JSON object, copied (a ``TypeError`` for anything else)."""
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
    """The :class:`EncoderIdentity` and model identity a ``bundle.json`` records.

    Raises:
        ModelLoadError: naming the field that is missing or malformed.
    """
    def read(name: str, parse: Callable[[], _Value]) -> _Value:
        try:
            return parse()
        except (KeyError, TypeError, ValueError, AttributeError, IndexError,
                OverflowError) as err:
            raise ModelLoadError(f"encoder bundle {path}: field '{name}' is missing or "
                                 f"malformed ({one_line(str(err), 120)}); re-export the "
                                 "bundle") from err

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

    preprocess = read("preprocess", preprocess_config)
    identity = EncoderIdentity(
        model_ref=model_ref,
        embedding_dim=read("embedding_dim", lambda: _positive(manifest["embedding_dim"])),
        logit_scale=read("logit_scale", lambda: _finite(manifest["logit_scale"])),
        preprocess=preprocess, device="cpu")
    return identity, read("identity", lambda: _text(manifest["identity"]))


def _positive(value: object) -> int:
    if isinstance(value, bool) or not isinstance(value, int) or value < 1:
        raise ValueError(f"expected a positive integer, got {shorten(value)}")
    return value


def text_embeddings(path: Path, embedding_dim: int) -> dict[str, NDArray[np.float32]]:
    """The prompt -> embedding rows of a bundle's ``text_embeddings.npz``.

    Raises:
        ModelLoadError: The file is missing or unreadable, or its arrays do not match.
    """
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


class BundleEmbedder(IdentifiedEncoder):
    """Image and (pre-computed) text embeddings from an encoder bundle, without torch.

    Args:
        folder: The bundle folder.
        backend: ``onnxruntime`` or ``openvino``.
        precision: ``fp32``, ``int8`` (onnxruntime) or ``bf16`` (openvino).
        threads: Encoder threads (``None``: half the cores, at least one).
        encode_missing: Encodes prompts the bundle lacks (e.g. in a process with torch);
            ``None``: such prompts are refused.

    Raises:
        ModelLoadError: The bundle is missing or broken, lacks the precision, or the runtime
            is not installed.
    """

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
        self._encoder = self._load_encoder(backend, precision, image_file)
        self._backend, self._precision = backend, precision
        self._identity, self._model_identity = manifest_identity(
            manifest, self._folder / MANIFEST)
        self._texts = TextEmbeddingCache(encode_missing or self._refuse_new_prompts,
                                         embedding_dim=self._identity.embedding_dim,
                                         rows=self._load_texts())

    def _load_encoder(self, backend: str, precision: str, image_file: Path) -> ImageEncoder:
        if backend == "onnxruntime":
            from clip_state_recognition.core.encoders.onnxruntime_encoder import (
                OnnxRuntimeImageEncoder)

            return OnnxRuntimeImageEncoder(image_file, threads=self._threads)
        from clip_state_recognition.core.encoders.openvino_encoder import OpenVinoImageEncoder

        return OpenVinoImageEncoder(image_file, precision=precision, threads=self._threads,
                                    blob_cache=None)

    def _load_texts(self) -> dict[str, NDArray[np.float32]]:
        path = self._folder / TEXT_EMBEDDINGS
        return text_embeddings(path, self.embedding_dim)


    @property
    def identity(self) -> str:
        """The model identity the bundle was exported from (what its exports are cached
        under, :func:`~clip_state_recognition.core.encoder_identity.model_identity`)."""
        return self._model_identity

    @property
    def backend(self) -> str:
        """The image encoder's backend."""
        return self._backend

    @property
    def precision(self) -> str:
        """The image encoder's precision."""
        return self._precision

    @property
    def threads(self) -> int:
        """The encoder threads."""
        return self._threads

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
        """One forward pass of the exported image tower."""
        return unit_rows(self._encoder.encode(preprocess_batch(images,
                                                               self._identity.preprocess)))

    def _refuse_new_prompts(self, missing: list[str]) -> NDArray[np.float32]:
        raise ModelLoadError(
            f"encoder bundle {self._folder}: {len(missing)} prompt(s) not in it, e.g. "
            f"'{missing[0]}'; re-export the bundle with these recognizers on a machine "
            f"with torch ('clip-state export --bundle {self._folder} --recognizers ...')")

    def __repr__(self) -> str:
        return (f"BundleEmbedder({self._folder}, {self._identity.model_ref.describe()}, "
                f"backend={self._backend}, precision={self._precision}, "
                f"threads={self._threads})")
