"""Image-encoder backends on the fixture model: parity with torch fp32, the export cache,
the fallback warning, ``auto``, threads, and identical decisions on the demo bag and D_eval."""

from __future__ import annotations

import json
import warnings
from pathlib import Path

import numpy as np
import pytest
import torch

from clip_state_recognition.bags.bag_files import list_image_topics
from clip_state_recognition.fixture.demo_patrol import DEMO_BAG, DEMO_LABELS
from clip_state_recognition.fixture.encoder_frames import (FIXTURE_RECOGNIZERS, demo_bag_frames,
                                                         eval_frames, fixture_recognizers)
from clip_state_recognition.cli.main import main
from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.encoders import available_cores, default_threads
from clip_state_recognition.core.encoders.encoder_cache import CACHE_ENV, cache_root
from clip_state_recognition.core.embedders import cache_key, model_identity
from clip_state_recognition.core.encoders import onnx_export
from clip_state_recognition.core.encoders.cpu_features import CpuFeatures, cpu_features
from clip_state_recognition.core.encoders.onnx_export import int8_scheme
from clip_state_recognition.core.encoders.exported import cpu_supports_bf16
from clip_state_recognition.core.encoders.parity import expected_agreement, probe_frames
from clip_state_recognition.core.encoders.selection import (REDUCED_PRECISION_MIN_GAIN,
                                                            encoder_cache_for, fastest)
from clip_state_recognition.core.model_spec import FIXTURE_DIR, ModelSpec
from clip_state_recognition.errors import EncoderFallbackWarning, ModelLoadError
from clip_state_recognition.fixture.check_frames import rendered_check_frames
from clip_state_recognition.usecases.decision_agreement import compare_decisions

torch.set_num_threads(1)

BF16 = pytest.mark.skipif(not cpu_supports_bf16(), reason="this CPU has no bf16")
PAIRS = [("onnxruntime", "fp32"), ("onnxruntime", "int8"), ("openvino", "fp32"),
         pytest.param("openvino", "bf16", marks=BF16)]
FP32_PAIRS = [("onnxruntime", "fp32"), ("openvino", "fp32")]
REDUCED_PAIRS = [("onnxruntime", "int8"), pytest.param("openvino", "bf16", marks=BF16)]
# The guarantee for a reduced precision judged by the fixture recognizers: it runs
# and agrees with torch fp32 on at least this fraction of the demo bag's and D_eval's frames
# for every recognizer, or it does not run and says why.
RUNS_AT_LEAST = 0.985


@pytest.fixture(scope="module")
def cache_dir(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return tmp_path_factory.mktemp("encoder_cache")


@pytest.fixture(scope="module")
def reference() -> ClipEmbedder:
    return ClipEmbedder(ModelSpec.fixture(), device="cpu", threads=1)


@pytest.fixture(scope="module")
def reference_embeddings(reference: ClipEmbedder) -> dict[str, np.ndarray]:
    return {"demo bag": reference.embed_images(demo_bag_frames().images),
            "D_eval": reference.embed_images(eval_frames().images)}


def make(backend: str, precision: str, cache_dir: Path, **options: object) -> ClipEmbedder:
    return ClipEmbedder(ModelSpec.fixture(), device="cpu", backend=backend,
                        precision=precision, threads=1, cache_dir=cache_dir, **options)


def fallback_messages(caught: list[warnings.WarningMessage]) -> list[str]:
    return [str(item.message) for item in caught
            if issubclass(item.category, EncoderFallbackWarning)]


@pytest.mark.parametrize(("backend", "precision"), PAIRS)
def test_backend_embeddings_match_torch_fp32(backend: str, precision: str, cache_dir: Path,
                                             reference: ClipEmbedder,
                                             reference_embeddings: dict[str, np.ndarray]):
    """fp32 always runs at a cosine of 0.9999; a reduced precision (judged by cosine here, no
    recognizers) runs at 0.995 on every frame, or falls back naming why."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EncoderFallbackWarning)
        embedder = make(backend, precision, cache_dir)
    if (embedder.backend, embedder.precision) != (backend, precision):
        assert precision != "fp32", fallback_messages(caught)
        (message,) = fallback_messages(caught)
        assert f"{backend} {precision} not used" in message and "cosine" in message
        return
    assert not fallback_messages(caught)
    required = 0.9999 if precision == "fp32" else 0.995
    frames = probe_frames(3, height=480, width=640)
    cosines = np.sum(embedder.embed_images(frames) * reference.embed_images(frames), axis=1)
    assert cosines.min() >= required
    for frame_set in (demo_bag_frames(), eval_frames()):
        candidate = embedder.embed_images(frame_set.images)
        row_cosines = np.sum(candidate * reference_embeddings[frame_set.name], axis=1)
        assert row_cosines.min() >= required, frame_set.name


def measured_agreement(embedder: ClipEmbedder, reference: ClipEmbedder,
                       reference_embeddings: dict[str, np.ndarray]) -> float:
    """The worst recognizer's agreement with torch fp32 over the demo bag and D_eval."""
    bank = RecognizerBank.build(fixture_recognizers(), reference)
    assert len(bank) == 12
    worst = 1.0
    for frame_set in (demo_bag_frames(), eval_frames()):
        agreement = compare_decisions(bank, reference_embeddings[frame_set.name],
                                      embedder.embed_images(frame_set.images),
                                      frame_set.labels)
        assert agreement.frames == len(frame_set.images)
        worst = min(worst, agreement.worst_recognizer_fraction)
    return worst


@pytest.mark.parametrize(("backend", "precision"), FP32_PAIRS)
def test_fp32_backends_decide_like_torch_on_demo_bag_and_d_eval(
        backend: str, precision: str, cache_dir: Path, reference: ClipEmbedder,
        reference_embeddings: dict[str, np.ndarray]):
    embedder = make(backend, precision, cache_dir)
    assert measured_agreement(embedder, reference, reference_embeddings) == 1.0


@pytest.mark.parametrize(("backend", "precision"), REDUCED_PAIRS)
def test_reduced_precision_runs_only_where_its_decisions_hold(
        backend: str, precision: str, cache_dir: Path, reference: ClipEmbedder,
        reference_embeddings: dict[str, np.ndarray]):
    """Judged by the fixture recognizers on rendered check frames: an int8 or bf16 encoder
    that runs agrees on >= 98.5 % of the demo bag's and D_eval's frames per recognizer; one
    that does not run names the recognizer, the agreement and, on a CPU without the
    instructions, what it lacks; and a rejection is not spurious (the measured agreement of
    the rejected encoder is below 99.5 %)."""
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EncoderFallbackWarning)
        embedder = make(backend, precision, cache_dir, parity_recognizers=fixture_recognizers(),
                        check_frames=rendered_check_frames())
    if (embedder.backend, embedder.precision) == (backend, precision):
        assert not fallback_messages(caught)
        assert measured_agreement(embedder, reference,
                                  reference_embeddings) >= RUNS_AT_LEAST
        return
    (message,) = fallback_messages(caught)
    assert f"running {backend} fp32 instead" in message
    assert "decides as with torch fp32 on" in message and "expected from their margins" in message
    missing = cpu_features().missing_for(precision)
    assert (missing in message) if missing else True
    assert (embedder.backend, embedder.precision) == (backend, "fp32")
    rejected = make(backend, precision, cache_dir)  # the same graph, judged by cosine alone
    if (rejected.backend, rejected.precision) == (backend, precision):
        assert measured_agreement(rejected, reference, reference_embeddings) < 0.995


@pytest.mark.skipif(cpu_features().int8_native, reason="this CPU has VNNI: 8-bit weights hold")
def test_8bit_weights_without_vnni_are_caught_by_the_decision_check(
        tmp_path: Path, monkeypatch: pytest.MonkeyPatch, reference: ClipEmbedder,
        reference_embeddings: dict[str, np.ndarray]):
    """The bug this check exists for: full-range int8 weights on an AVX2-only CPU flip
    decisions (measured 92.8 % for the worst recognizer on the demo bag) while their embedding
    cosine looks fine on probe frames."""
    vnni = CpuFeatures("a CPU with VNNI", frozenset({"avx2", "avx512f", "avx512_vnni"}))
    monkeypatch.setattr(onnx_export, "cpu_features", lambda: vnni)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always", EncoderFallbackWarning)
        checked = make("onnxruntime", "int8", tmp_path, parity_recognizers=fixture_recognizers(),
                       check_frames=rendered_check_frames())
    assert (checked.backend, checked.precision) == ("onnxruntime", "fp32")
    assert encoder_cache_for(ModelSpec.fixture(), (64, 64), tmp_path).onnx_path(
        "int8").is_file(), "the 8-bit graph was not the one checked"
    (message,) = fallback_messages(caught)
    assert "onnxruntime int8 not used, running onnxruntime fp32 instead" in message
    unchecked = make("onnxruntime", "int8", tmp_path)
    assert measured_agreement(unchecked, reference, reference_embeddings) < RUNS_AT_LEAST


@pytest.mark.skipif(cpu_supports_bf16(), reason="this CPU has bf16")
def test_bf16_without_bf16_instructions_is_refused_before_any_export(tmp_path: Path):
    with pytest.warns(EncoderFallbackWarning, match=r"refused before export: .* has no bf16 "
                      r"instructions \(amx_bf16 or avx512_bf16\)") as caught:
        embedder = make("openvino", "bf16", tmp_path)
    assert len(fallback_messages(caught.list)) == 1
    assert (embedder.backend, embedder.precision) == ("openvino", "fp32")
    cache = encoder_cache_for(ModelSpec.fixture(), (64, 64), tmp_path)
    assert not cache.openvino_blobs("bf16").exists()


def test_auto_precision_takes_the_fastest_candidate_that_holds(cache_dir: Path):
    embedder = make("auto", "auto", cache_dir, parity_recognizers=fixture_recognizers(),
                    check_frames=rendered_check_frames())
    choice = embedder.encoder_choice
    tried = {item.label for item in choice.candidates}
    assert {"torch fp32", "onnxruntime fp32", "onnxruntime int8", "openvino fp32"} <= tried
    assert ("openvino bf16" in tried) == cpu_features().bf16_native
    held = [item for item in choice.candidates if item.problem is None]
    best = held[fastest([(item.ms_per_frame or 0.0, item.precision) for item in held])]
    assert (embedder.backend, embedder.precision) == (best.backend, best.precision)
    assert choice.fallback_reason is None
    for item in choice.candidates:
        if item.problem is not None:
            assert "decides as with torch fp32 on" in item.problem or \
                "refused before export" in item.problem
    assert (choice.backend, choice.precision) == (best.backend, best.precision) and choice.cpu


@pytest.mark.parametrize(("timed", "chosen"), [
    ([(10.0, "fp32"), (8.0, "int8")], 1),            # clearly faster: the reduced precision
    ([(10.0, "fp32"), (9.5, "int8")], 0),            # a near-tie goes to fp32
    ([(12.0, "fp32"), (10.0, "fp32"), (9.5, "bf16")], 1),  # the fastest fp32 of several
    ([(9.0, "fp32"), (10.0, "int8")], 0),
    ([(10.0, "int8"), (7.0, "bf16")], 1),            # no fp32 candidate: the fastest
])
def test_a_reduced_precision_must_be_clearly_faster_than_fp32(timed, chosen):
    assert REDUCED_PRECISION_MIN_GAIN == pytest.approx(0.10)
    assert fastest(timed) == chosen


def test_auto_precision_without_recognizers_stays_at_fp32(cache_dir: Path):
    embedder = make("auto", "auto", cache_dir)
    assert {item.precision for item in embedder.encoder_choice.candidates} == {"fp32"}


def test_expected_agreement_pairs_every_margin_with_every_error():
    reference = np.array([[0.5], [-0.5], [0.01], [-0.02]])
    assert expected_agreement(reference, reference)[0] == 1.0
    shifted = reference + np.array([[0.0], [0.0], [0.0], [-0.03]])
    # of the 16 (margin, error) pairs only 0.01 - 0.03 changes sign
    assert expected_agreement(reference, shifted)[0] == pytest.approx(1 - 1 / 16)
    assert expected_agreement(np.zeros((0, 2)), np.zeros((0, 2))).tolist() == [1.0, 1.0]


def test_embeddings_keep_the_public_shape_and_norm(cache_dir: Path):
    embedder = make("onnxruntime", "int8", cache_dir)
    images = embedder.embed_images(probe_frames(5))
    assert images.shape == (5, embedder.embedding_dim) and images.dtype == np.float32
    np.testing.assert_allclose(np.linalg.norm(images, axis=1), 1.0, atol=1e-5)
    assert embedder.embed_images([]).shape == (0, embedder.embedding_dim)
    assert embedder.embed_texts(["an open door"]).shape == (1, embedder.embedding_dim)
    assert "backend=onnxruntime, precision=int8, threads=1" in repr(embedder)


def test_second_start_reuses_the_cached_export(cache_dir: Path):
    make("openvino", "fp32", cache_dir)
    cache = encoder_cache_for(ModelSpec.fixture(), (64, 64), cache_dir)
    files = [cache.onnx_path("fp32"), cache.openvino_ir("fp32")]
    before = [path.stat().st_mtime_ns for path in files]
    recorded = cache.read_identity()
    make("openvino", "fp32", cache_dir)
    assert [path.stat().st_mtime_ns for path in files] == before
    assert cache.read_identity() == recorded
    assert recorded["identity"] == model_identity(ModelSpec.fixture())
    assert any(cache.openvino_blobs("fp32").iterdir()), "compiled form not cached"


def test_cache_folder_follows_the_weights_not_the_name():
    by_folder = ModelSpec(name="other-label", pretrained=None, config=FIXTURE_DIR)
    assert cache_key(by_folder, (64, 64)) == cache_key(ModelSpec.fixture(), (64, 64))
    assert cache_key(ModelSpec.tiny_random(), (32, 32)) != cache_key(ModelSpec.fixture(),
                                                                      (64, 64))
    random_b32 = ModelSpec(name="ViT-B-32", pretrained=None)
    assert model_identity(random_b32) != model_identity(ModelSpec(name="ViT-B-32"))


def test_cache_root_option_then_environment_then_xdg(monkeypatch: pytest.MonkeyPatch,
                                                     tmp_path: Path):
    monkeypatch.delenv(CACHE_ENV, raising=False)
    monkeypatch.setenv("XDG_CACHE_HOME", str(tmp_path / "xdg"))
    assert cache_root() == tmp_path / "xdg" / "clip_state_recognition" / "encoders"
    monkeypatch.setenv(CACHE_ENV, str(tmp_path / "env"))
    assert cache_root() == tmp_path / "env"
    assert cache_root(tmp_path / "option") == tmp_path / "option"


def test_a_broken_cached_export_falls_back_to_torch_with_one_warning(tmp_path: Path):
    cache = encoder_cache_for(ModelSpec.fixture(), (64, 64), tmp_path)
    cache.ensure_folder()
    cache.onnx_path("fp32").write_bytes(b"not an onnx graph")
    with pytest.warns(EncoderFallbackWarning) as caught:
        embedder = make("onnxruntime", "fp32", tmp_path)
    assert len(caught) == 1
    message = str(caught[0].message)
    assert "onnxruntime fp32" in message and str(cache.onnx_path("fp32")) in message
    assert (embedder.backend, embedder.precision) == ("torch", "fp32")
    assert embedder.encoder_choice.fallback_reason is not None
    assert embedder.embed_images(probe_frames(2)).shape == (2, embedder.embedding_dim)


def test_an_export_of_other_weights_fails_parity_and_falls_back(tmp_path: Path):
    other = ClipEmbedder(ModelSpec.fixture(), device="cpu", threads=1)
    torch.manual_seed(3)
    with torch.no_grad():
        for parameter in other.model.visual.parameters():
            parameter.add_(0.05 * torch.randn_like(parameter))
    cache = encoder_cache_for(ModelSpec.fixture(), (64, 64), tmp_path)
    cache.ensure_folder()
    from clip_state_recognition.core.encoders.onnx_export import export_image_tower

    export_image_tower(other.model.visual, (64, 64), cache.onnx_path("fp32"))
    with pytest.warns(EncoderFallbackWarning, match=r"embedding cosine 0\.\d+ vs torch fp32 "
                      r"is below 0\.9999"):
        embedder = make("onnxruntime", "fp32", tmp_path)
    assert embedder.backend == "torch"


def test_auto_picks_a_backend_that_passed_parity(cache_dir: Path):
    embedder = make("auto", "fp32", cache_dir)
    choice = embedder.encoder_choice
    tried = {item.backend for item in choice.candidates}
    assert tried == {"torch", "onnxruntime", "openvino"}
    best = min((item for item in choice.candidates if item.problem is None),
               key=lambda item: item.ms_per_frame or 0.0)
    assert embedder.backend == best.backend
    assert choice.fallback_reason is None


def test_precisions_a_backend_lacks_are_refused_with_the_ones_that_have_them():
    with pytest.raises(ModelLoadError, match="backend 'onnxruntime' has no precision 'bf16'.*"
                       "openvino"):
        ClipEmbedder(ModelSpec.fixture(), device="cpu", backend="onnxruntime",
                     precision="bf16")
    with pytest.raises(ModelLoadError, match="backend 'torch' has no precision 'int8'"):
        ClipEmbedder(ModelSpec.fixture(), device="cpu", precision="int8")
    with pytest.raises(ModelLoadError, match="runs on the CPU"):
        ClipEmbedder(ModelSpec.fixture(), device="cuda", backend="openvino")
    with pytest.raises(ModelLoadError, match="threads 0"):
        ClipEmbedder(ModelSpec.fixture(), device="cpu", threads=0)


def test_threads_default_to_half_the_cores_and_reach_the_runtime(cache_dir: Path):
    assert default_threads() == max(1, available_cores() // 2)
    embedder = ClipEmbedder(ModelSpec.fixture(), device="cpu", backend="onnxruntime",
                            threads=2, cache_dir=cache_dir)
    assert embedder.threads == 2 == torch.get_num_threads()
    assert embedder.encoder_choice.encoder.threads == 2
    torch.set_num_threads(1)


def test_export_command_prepares_every_backend_for_the_next_start(tmp_path: Path,
                                                                  capsys: pytest.CaptureFixture):
    code = main(["export", "--model-config", str(FIXTURE_DIR), "--cache-dir", str(tmp_path),
                 "--threads", "1"])
    output = capsys.readouterr().out
    assert code == 0, output
    for line in ("onnxruntime fp32: ready", "onnxruntime int8: ready", "openvino fp32: ready"):
        assert line in output
    cache = encoder_cache_for(ModelSpec.fixture(), (64, 64), tmp_path)
    assert cache.onnx_path(int8_scheme().name).is_file() and cache.openvino_ir().is_file()
    before = cache.onnx_path("fp32").stat().st_mtime_ns
    make("onnxruntime", "fp32", tmp_path)
    assert cache.onnx_path("fp32").stat().st_mtime_ns == before


def test_embed_command_takes_the_encoder_options(tmp_path: Path):
    from clip_state_recognition.cli.main import build_parser

    args = build_parser().parse_args(["embed", "data", "--prompts", "p.yaml", "--out", "o.npz",
                                      "--backend", "onnxruntime", "--precision", "int8",
                                      "--threads", "2", "--cache-dir", str(tmp_path)])
    assert (args.backend, args.precision, args.threads, args.cache_dir) == (
        "onnxruntime", "int8", 2, tmp_path)
    evaluate = build_parser().parse_args(["evaluate", "--recognizers", "r.yaml", "--backend",
                                          "auto"])
    assert (evaluate.backend, evaluate.threads) == ("auto", None)


def test_evaluate_on_the_demo_bag_with_onnxruntime_publishes_torchs_decisions(
        cache_dir: Path, tmp_path: Path):
    results = {}
    for backend in ("torch", "onnxruntime"):
        out = tmp_path / f"{backend}.json"
        code = main(["evaluate", "--bag", str(DEMO_BAG), "--labels", str(DEMO_LABELS),
                     "--recognizers", str(FIXTURE_RECOGNIZERS), "--model-config",
                     str(FIXTURE_DIR), "--device", "cpu", "--backend", backend,
                     "--precision", "fp32", "--threads", "1", "--cache-dir", str(cache_dir),
                     "--json", str(out)])
        assert code == 0
        results[backend] = json.loads(out.read_text())
    torch_frames, ort_frames = results["torch"]["frames"], results["onnxruntime"]["frames"]
    (topic,) = list_image_topics(DEMO_BAG)
    assert len(torch_frames) == len(ort_frames) == topic.count
    assert [frame["states"] for frame in ort_frames] == [frame["states"] for frame in torch_frames]
