"""Property-based tests of the ``.npz`` and JSON readers: a value or the package's error, fast.

Similarity files, a bundle's ``bundle.json`` and ``text_embeddings.npz``, the encoder
cache's ``identity.json``, the weights-fingerprint cache and a Triton server's model
configuration, each generated from a good one (fields replaced, dropped, added; bytes
flipped or cut) and read back: the only outcomes allowed are a valid object or the
package's error in one short line naming the file (``fuzz_support.check_reader``).
"""

from __future__ import annotations

import io
import json
import struct
import time
import zipfile
from pathlib import Path
from typing import Any

import numpy as np
import pytest
from fuzz_support import VALUES, check_reader, mutated_documents, mutated_texts
from hypothesis import given
from hypothesis import strategies as st
from hypothesis.extra import numpy as hnp

from clip_state_recognition.core.embedders import EncoderIdentity
from clip_state_recognition.core.image_decode import read_serialized_image
from clip_state_recognition.core.encoders.exported import (
    manifest_identity,
    read_manifest,
    text_embeddings,
)
from clip_state_recognition.core.encoders.encoder_cache import EncoderCache
from clip_state_recognition.core.weights_fingerprint import _read_cache
from clip_state_recognition.core.model_spec import ModelRef
from clip_state_recognition.core.preprocess import PreprocessConfig
from clip_state_recognition.serving.triton_protocol import (
    identity_parameters,
    parse_identity_parameters,
)
from clip_state_recognition.errors import ModelLoadError, SimilarityFileError
from clip_state_recognition.offline.similarity_file import SimilaritySet, load_similarities

GOOD_SIMILARITIES: dict[str, Any] = {
    "task": np.array("door_open"), "prompts": np.array(["an open door", "a closed door"]),
    "polarity": np.array([1, -1]), "a_opt": np.array([[0.3, 0.1], [0.1, 0.3]]),
    "y_opt": np.array([1, -1]), "ids_opt": np.array(["opt/0", "opt/1"]),
    "a_eval": np.array([[0.2, 0.1]]), "y_eval": np.array([1]), "model": np.array("tiny"),
}
IDENTITY = EncoderIdentity(
    model_ref=ModelRef("fixture-clip", None, "ab" * 32, "cd" * 32), embedding_dim=4,
    logit_scale=100.0, preprocess=PreprocessConfig(size=(32, 32)), device="cpu")
GOOD_MANIFEST: dict[str, Any] = {
    "format": 1, "identity": "fixture-clip@abab",
    "model_ref": {"name": "fixture-clip", "pretrained": None, "checkpoint_sha256": "ab" * 32,
                  "weights_sha256": None},
    "embedding_dim": 4, "logit_scale": 100.0,
    "preprocess": {"size": [32, 32], "mean": [0.5, 0.5, 0.5], "std": [0.2, 0.2, 0.2],
                   "interpolation": "bicubic", "resize_mode": "shortest", "fill_color": 0},
    "parity_min_cosine": {"onnxruntime/fp32": 0.99}, "recognizers": ["door_open"],
    "prompts": 2,
}
ARRAYS = hnp.arrays(
    dtype=st.sampled_from([np.int64, np.float64, np.float32, np.bool_, np.complex128,
                           np.dtype("<U6"), np.dtype("S3"), np.dtype([("a", "<i4")])]),
    shape=hnp.array_shapes(min_dims=0, max_dims=3, max_side=4))
FIELD_NAMES = st.sampled_from(sorted(GOOD_SIMILARITIES) + ["model_name", "ids_eval", "x"])


@st.composite
def npz_bytes(draw: st.DrawFn, good: dict[str, Any]) -> bytes:
    """An ``.npz`` of ``good``'s arrays with some replaced, dropped or added, then maybe
    with bytes flipped or the archive cut short."""
    fields = dict(good)
    for _ in range(draw(st.integers(min_value=0, max_value=3))):
        name = draw(FIELD_NAMES | st.sampled_from(sorted(good)))
        if draw(st.booleans()):
            fields[name] = draw(ARRAYS)
        else:
            fields.pop(name, None)
    buffer = io.BytesIO()
    np.savez(buffer, **fields)
    data = bytearray(buffer.getvalue())
    for _ in range(draw(st.integers(min_value=0, max_value=2))):
        if not data:
            break
        position = draw(st.integers(min_value=0, max_value=len(data) - 1))
        if draw(st.booleans()):
            data[position] = draw(st.integers(min_value=0, max_value=255))
        else:
            del data[position:]
    return bytes(data)


@given(data=npz_bytes(GOOD_SIMILARITIES))
def test_similarity_files_load_or_are_refused_in_one_line(tmp_path: Path, data: bytes) -> None:
    path = tmp_path / "door_open.npz"
    path.write_bytes(data)
    result = check_reader(lambda: load_similarities(path), SimilarityFileError,
                          source=str(path))
    assert result is None or isinstance(result, SimilaritySet)


def test_a_zip_bomb_similarity_file_is_refused_before_it_is_inflated(tmp_path: Path) -> None:
    path = tmp_path / "bomb.npz"
    chunk = b"\0" * (1024 * 1024)
    with zipfile.ZipFile(path, "w", compression=zipfile.ZIP_DEFLATED) as archive:
        with archive.open("a_opt.npy", "w", force_zip64=True) as member:
            for _ in range(257):  # 257 MiB of zeros in a file of about 250 KiB
                member.write(chunk)
    assert path.stat().st_size < 2 * 1024 * 1024
    start = time.perf_counter()
    with pytest.raises(SimilarityFileError, match=r"bomb.npz: .*declare 269484\d+ bytes"):
        load_similarities(path)
    assert time.perf_counter() - start < 1.0


@given(manifest=mutated_documents(GOOD_MANIFEST) | VALUES,
       cut=st.none() | st.integers(min_value=0, max_value=400))
def test_bundle_manifests_load_or_are_refused_in_one_line(tmp_path: Path, manifest: Any,
                                                          cut: int | None) -> None:
    text = json.dumps(manifest, default=str)
    (tmp_path / "bundle.json").write_text(text if cut is None else text[:cut])
    path = tmp_path / "bundle.json"

    def read() -> tuple[EncoderIdentity, str]:
        return manifest_identity(read_manifest(tmp_path), path)

    result = check_reader(read, ModelLoadError, source=str(tmp_path))
    assert result is None or isinstance(result[0], EncoderIdentity)


@given(data=npz_bytes({"prompts": np.array(["an open door", "a closed door"]),
                       "embeddings": np.eye(2, 4, dtype=np.float32)}))
def test_bundle_text_embeddings_load_or_are_refused_in_one_line(tmp_path: Path,
                                                                data: bytes) -> None:
    path = tmp_path / "text_embeddings.npz"
    path.write_bytes(data)
    result = check_reader(lambda: text_embeddings(path, 4), ModelLoadError, source=str(path))
    assert result is None or all(row.shape == (4,) for row in result.values())


@given(text=mutated_texts(json.dumps({"identity": "fixture-clip@abab", "onnx": "ok"}))
       | st.text(max_size=200))
def test_an_encoder_cache_identity_file_reads_as_a_mapping_whatever_it_holds(
        tmp_path: Path, text: str) -> None:
    cache = EncoderCache(tmp_path, "fixture-clip@abab")
    cache.ensure_folder()
    (cache.folder / "identity.json").write_text(text)
    assert isinstance(check_reader(cache.read_identity, ()), dict)


@given(text=mutated_texts(json.dumps({"/w.pt|10|20": "ab" * 32})) | st.text(max_size=200))
def test_the_fingerprint_cache_reads_as_a_mapping_whatever_it_holds(tmp_path: Path,
                                                                   text: str) -> None:
    path = tmp_path / "weights_fingerprints.json"
    path.write_text(text)
    assert isinstance(check_reader(lambda: _read_cache(path), ()), dict)


@given(parameters=mutated_documents(identity_parameters(IDENTITY)))
def test_a_triton_model_configuration_gives_an_identity_or_a_value_error(
        parameters: Any) -> None:
    # The contract of parse_identity_parameters: ValueError naming the model and server,
    # which TritonEncoder re-raises as EncoderServerError.
    result = check_reader(lambda: parse_identity_parameters(parameters, where="server X"),
                          ValueError, source="server X")
    assert result is None or isinstance(result, EncoderIdentity)


GOOD_CDR_IMAGE = (b"\0\1\0\0" + struct.pack("<iII", 5, 6, 4) + b"cam\0"
                  + struct.pack("<III", 2, 2, 5) + b"rgb8\0\0\0\0"
                  + struct.pack("<II", 6, 12) + bytes(range(12)))


@given(raw=st.binary(max_size=120) | st.builds(
    lambda cut, flips: bytes(byte ^ flips.get(index, 0) for index, byte
                             in enumerate(GOOD_CDR_IMAGE[:cut])),
    st.integers(0, len(GOOD_CDR_IMAGE)),
    st.dictionaries(st.integers(0, len(GOOD_CDR_IMAGE) - 1), st.integers(1, 255), max_size=4)))
def test_any_bytes_read_as_a_serialized_image_within_them_or_as_none(raw: bytes) -> None:
    image = read_serialized_image(raw, lambda *header: header)
    if image is not None:
        assert len(image.data) <= len(raw) - 4 and isinstance(image.encoding, str)
        assert all(0 <= value < 2**32 for value in (image.height, image.width, image.step))
