"""The exported encoder prepared by a child process (``usecases/prepared_encoder``).

A real child chooses and writes the encoder for the tiny random model; the process that asked
then embeds with it without torch, as the in-process embedder does. The choice is reused
without a child while model, request, CPU and recognizer files are the same, and made again
when a recognizer file changes; a child's error reaches the caller with its message.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import pytest
import torch

from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.encoders.exported import BundleEmbedder
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.recognizer_file import Provenance, Recognizer, save_recognizer
from clip_state_recognition.errors import ModelLoadError
from clip_state_recognition.usecases import prepared_encoder
from clip_state_recognition.usecases.encoder_setup import (
    EncoderOptions,
    build_local_embedder,
    encoder_summary,
)
from clip_state_recognition.usecases.prepared_encoder import (
    prepare_encoder,
    prepare_request,
    prepared_folder,
)

pytest.importorskip("onnxruntime")
torch.set_num_threads(1)
SPEC = ModelSpec.tiny_random()


def _recognizer_file(folder: Path, name: str, texts: tuple[str, str]) -> Path:
    recognizer = Recognizer.from_arrays(
        name=name, texts=list(texts), polarity=[1, -1], weights=[1.0, -1.0], threshold=0.0,
        model=SPEC.model_ref(), provenance=Provenance(method="OPT-2", fitted=True))
    path = folder / f"{name}.yaml"
    save_recognizer(recognizer, path)
    return path


def _request(tmp_path: Path, recognizers: list[Path]) -> dict:
    return prepare_request(SPEC, backend="onnxruntime", precision="fp32", device="cpu",
                           threads=1, cache_dir=tmp_path / "cache", parity_frames=None,
                           recognizer_paths=recognizers)


def test_the_child_prepares_what_the_caller_runs_without_torch(tmp_path: Path):
    recognizer = _recognizer_file(tmp_path, "door_open", ("an open door", "a closed door"))
    options = EncoderOptions(backend="onnxruntime", precision="fp32", device="cpu", threads=1,
                             cache_dir=tmp_path / "cache")
    lines: list[str] = []
    embedder, choice = build_local_embedder(SPEC, options, warn=lines.append,
                                            info=lines.append, recognizer_paths=[recognizer])
    assert isinstance(embedder, BundleEmbedder)
    assert (choice.backend, choice.precision) == ("onnxruntime", "fp32")
    assert any("prepared in a child process" in line for line in lines), lines
    summary = encoder_summary(embedder, options, choice)
    assert (summary.backend, summary.precision, summary.cpu) == ("onnxruntime", "fp32",
                                                                 choice.cpu)

    reference = ClipEmbedder(SPEC, device="cpu", threads=1)
    texts = ["an open door", "a closed door"]
    np.testing.assert_allclose(embedder.embed_texts(texts), reference.embed_texts(texts),
                               atol=1e-6)
    frame = np.random.default_rng(3).integers(0, 255, (48, 64, 3), dtype=np.uint8)
    cosine = float(embedder.embed_image(frame) @ reference.embed_image(frame))
    assert cosine > 0.9999

    new = ["a purple elephant on a sofa"]
    np.testing.assert_allclose(embedder.embed_texts(new), reference.embed_texts(new),
                               atol=1e-5)
    assert embedder.prompts_encoded == 1
    assert any("1 prompt(s) the encoder cache lacked encoded in a child process" in line
               for line in lines), lines


def test_a_prepared_choice_is_reused_until_a_recognizer_file_changes(tmp_path: Path,
                                                                      monkeypatch):
    recognizer = _recognizer_file(tmp_path, "light_on", ("a lamp that is on", "a dark lamp"))
    request = _request(tmp_path, [tmp_path])
    folder, choice = prepare_encoder(request, log=lambda line: None)
    assert folder == prepared_folder(request) and folder.is_dir()
    assert not list(folder.parent.glob(".*")), "the child's scratch folder was left behind"

    def no_child(arguments, error_file):
        raise AssertionError(f"a child ran for a prepared request: {arguments}")

    monkeypatch.setattr(prepared_encoder, "_run_child", no_child)
    assert prepare_encoder(request, log=lambda line: None) == (folder, choice)

    _recognizer_file(tmp_path, "light_on", ("a lamp that is on", "a lamp that is off"))
    assert recognizer.is_file()
    assert prepared_folder(request) != folder, "changed recognizers must be judged again"


def test_a_childs_error_reaches_the_caller_with_its_message(tmp_path: Path):
    missing = tmp_path / "no_such_weights.pt"
    request = prepare_request(ModelSpec(name="ViT-B-32", pretrained=None, checkpoint=missing),
                              backend="onnxruntime", precision="fp32", device="cpu",
                              threads=1, cache_dir=tmp_path / "cache", parity_frames=None,
                              recognizer_paths=[])
    with pytest.raises(ModelLoadError, match="no_such_weights.pt"):
        prepare_encoder(request, log=lambda line: None)
    assert not list((tmp_path / "cache" / prepared_encoder.PREPARED_FOLDER).iterdir())


def test_a_cache_that_cannot_be_written_is_one_clear_error(tmp_path: Path):
    blocker = tmp_path / "not_a_folder"
    blocker.write_text("a file where the cache should be")
    request = prepare_request(SPEC, backend="onnxruntime", precision="fp32", device="cpu",
                              threads=1, cache_dir=blocker, parity_frames=None,
                              recognizer_paths=[])
    with pytest.raises(ModelLoadError, match="encoder_cache_dir"):
        prepare_encoder(request, log=lambda line: None)


def test_a_reload_judges_only_a_reduced_precision_again(monkeypatch, tmp_path: Path):
    from clip_state_recognition.usecases import encoder_setup
    from clip_state_recognition.usecases.encoder_setup import (EncoderOptions, EncoderSummary,
                                                               rejudged_embedder)

    calls: list[list[Path]] = []

    def fake_build(spec, options, *, warn, info, recognizer_paths):
        calls.append(list(recognizer_paths))
        return "embedder", "choice"

    monkeypatch.setattr(encoder_setup, "build_local_embedder", fake_build)
    paths = [tmp_path / "recognizers"]
    spec = ModelSpec.tiny_random()

    def judged(summary: EncoderSummary | None, **options) -> object:
        return rejudged_embedder(spec, EncoderOptions(**options), summary, warn=print,
                                 info=print, recognizer_paths=paths)

    int8 = EncoderSummary("onnxruntime", "int8", "cpu", 1)
    assert judged(int8, backend="onnxruntime", precision="int8") == ("embedder", "choice")
    assert judged(EncoderSummary("openvino", "bf16", "cpu", 1), backend="auto",
                  precision="auto") == ("embedder", "choice")
    assert calls == [paths, paths]
    assert judged(EncoderSummary("onnxruntime", "fp32", "cpu", 1), backend="auto",
                  precision="auto") is None
    assert judged(None, backend="auto", precision="auto") is None
    assert judged(EncoderSummary("torch", "bf16", "cpu", 1), backend="torch",
                  precision="bf16") is None
    assert judged(EncoderSummary("bundle:onnxruntime", "int8", "cpu", 1),
                  bundle=tmp_path, precision="int8") is None
    assert len(calls) == 2
