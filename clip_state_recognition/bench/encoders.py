"""Benchmark section ``encoders``: each encoder backend x precision against torch fp32."""

from __future__ import annotations

import copy
import statistics
import tempfile
import time
import warnings
from functools import partial
from pathlib import Path

import numpy as np
import torch

from clip_state_recognition.fixture.encoder_frames import (FrameSet, demo_bag_frames,
                                                         eval_frames, fixture_recognizers)
from clip_state_recognition.core.bank import RecognizerBank
from clip_state_recognition.core.clip_model import ClipModel
from clip_state_recognition.core.embedding import ClipEmbedder, TorchImageEncoder
from clip_state_recognition.core.encoders import ImageEncoder, backend_installed
from clip_state_recognition.core.encoders.cpu_features import cpu_features
from clip_state_recognition.core.encoders.onnx_export import int8_scheme
from clip_state_recognition.core.encoders.exported import cpu_supports_bf16
from clip_state_recognition.core.encoders.parity import probe_frames, row_cosines
from clip_state_recognition.core.encoders.selection import (build_exported_encoder,
                                                            encoder_cache_for)
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.preprocess import preprocess_batch
from clip_state_recognition.usecases.decision_agreement import (DecisionAgreement,
                                                                compare_decisions)

VIT = ModelSpec(name="ViT-B-32", pretrained=None)
THREADS = (1, 2)
BATCHES = (1, 4)
MAX_LISTED_DIFFERENCES = 8
ROUNDS = 20
QUICK_ROUNDS = 5
NOT_OFFERED = (
    "Variants tried and not offered (measured on 2026-12-15 on a 2-core Xeon VM with AVX-512 "
    "VNNI, AVX-512 BF16 and AMX, while other work loaded it; not re-measured by this section): "
    "OpenVINO running the dynamically quantised ONNX graph ran at 0.62x the speed of torch fp32 "
    "(ViT-B-32, 1 thread, batch 1), so OpenVINO has no int8 precision. The int8 variants, "
    "compared on the fixture model by the demo-bag frames on which all 12 recognizers decide as "
    "torch fp32 does: per-tensor dynamic weights 95.3 %, per-channel dynamic weights 97.5 % (the "
    "one shipped), per-channel weights on the MLP matrices only 98.6 % (speed not measured; not "
    "shipped), static QDQ quantisation calibrated on the fixture D_opt renders 65.9 % (embedding "
    "cosine 0.978): static calibration is much worse, so it is not offered. On a 2-core AMD EPYC "
    "(AVX2 only, 7-bit weights), 2026-12-22, by the worst of the 12 recognizers over the demo bag "
    "and D_eval and by ViT-B-32's time per frame: the first and last weight layer at fp32 (the "
    "one shipped for such CPUs; its figures are the int8 rows above) agreed better than 7-bit "
    "weights "
    "everywhere and was faster than both that and int8 on the MLP matrices only.")
"""What was tried and rejected: facts of a dated experiment, not figures of this run."""


def _pairs() -> list[tuple[str, str]]:
    pairs = [("torch", "fp32"), ("torch", "bf16")]
    if backend_installed("onnxruntime"):
        pairs += [("onnxruntime", "fp32"), ("onnxruntime", "int8")]
    if backend_installed("openvino"):
        pairs += [("openvino", "fp32")] + ([("openvino", "bf16")] if cpu_supports_bf16() else [])
    return pairs


def _encoder(embedder: ClipEmbedder, bf16_model: ClipModel, backend: str,
             precision: str, threads: int, cache_dir: Path) -> ImageEncoder:
    torch.set_num_threads(threads)
    if backend == "torch":
        model = embedder.model if precision == "fp32" else bf16_model
        dtype = torch.float32 if precision == "fp32" else torch.bfloat16
        return TorchImageEncoder(model, device=torch.device("cpu"), dtype=dtype)
    return build_exported_encoder(
        backend, precision, visual=embedder.model.visual, image_size=embedder.image_size,
        cache=encoder_cache_for(embedder.spec, embedder.image_size, cache_dir),
        threads=threads)


def _timing_rows(label: str, spec: ModelSpec, cache_dir: Path, *, quick: bool) -> list[str]:
    embedder = ClipEmbedder(spec, device="cpu", threads=1)
    bf16_model = copy.deepcopy(embedder.model).to(torch.bfloat16)
    pixels = preprocess_batch(probe_frames(4, height=480, width=640), embedder.preprocess_config)
    repeats = QUICK_ROUNDS if quick else ROUNDS
    durations: dict[tuple[str, str, int, int], list[float]] = {}
    for threads in THREADS:
        encoders = {pair: _encoder(embedder, bf16_model, *pair, threads, cache_dir)
                    for pair in _pairs()}
        torch.set_num_threads(threads)
        for encoder in encoders.values():
            encoder.encode(pixels)
        for _ in range(repeats):  # round-robin: load from other processes hits all alike
            for (backend, precision), encoder in encoders.items():
                for batch in BATCHES:
                    start = time.perf_counter()
                    encoder.encode(pixels[:batch])
                    durations.setdefault((backend, precision, threads, batch), []).append(
                        time.perf_counter() - start)
    torch.set_num_threads(1)
    measured = {key: statistics.median(values) * 1e3 for key, values in durations.items()}
    rows = []
    for backend, precision in _pairs():
        cells = []
        for threads in THREADS:
            for batch in BATCHES:
                value = measured[backend, precision, threads, batch]
                base = measured["torch", "fp32", threads, batch]
                cells.append(f"{value:.1f} ({base / value:.2f}x)")
        rows.append(f"| {label} | {backend} | {precision} | " + " | ".join(cells) + " |")
    return rows


def _export_rows(spec: ModelSpec, label: str) -> list[str]:
    rows = []
    with tempfile.TemporaryDirectory(prefix="bench_encoder_cache_") as folder:
        start = time.perf_counter()
        torch_embedder = ClipEmbedder(spec, device="cpu", threads=1)
        torch_start = time.perf_counter() - start
        for backend, precision in [pair for pair in _pairs() if pair[0] != "torch"]:
            start_embedder = partial(ClipEmbedder, spec, device="cpu", backend=backend,
                                     precision=precision, threads=1, cache_dir=folder)
            start = time.perf_counter()
            cold = start_embedder()
            cold_s = time.perf_counter() - start
            start = time.perf_counter()
            with warnings.catch_warnings():
                warnings.simplefilter("error")
                warm = start_embedder()
            warm_s = time.perf_counter() - start
            assert (cold.backend, warm.backend) == (backend, backend)
            rows.append(f"| {label} | {backend} {precision} | {cold_s:.1f} | {warm_s:.2f} | "
                        f"{torch_start:.2f} |")
        cache = encoder_cache_for(torch_embedder.spec, torch_embedder.image_size, folder)
        exports = {key.split(".", 1)[1]: value for key, value in cache.read_identity().items()
                   if key.startswith("export_s.")}
    listed = ", ".join(f"{name} {seconds:.1f} s" for name, seconds in sorted(exports.items()))
    return rows + [f"| {label} | export steps: {listed} | | | |"]


def _margins(agreement: DecisionAgreement) -> str:
    shown = [f"{item.frame} {item.recognizer} {item.reference_margin:+.5f} -> "
             f"{item.candidate_margin:+.5f}"
             for item in agreement.differences[:MAX_LISTED_DIFFERENCES]]
    more = len(agreement.differences) - len(shown)
    return "; ".join(shown) + (f"; and {more} more" if more > 0 else "") if shown else "none"


def _parity_rows(cache_dir: Path) -> tuple[list[str], list[str]]:
    reference = ClipEmbedder(ModelSpec.fixture(), device="cpu", threads=1)
    bank = RecognizerBank.build(fixture_recognizers(), reference)
    sets: tuple[FrameSet, ...] = (demo_bag_frames(), eval_frames())
    expected = {frame_set.name: reference.embed_images(frame_set.images) for frame_set in sets}
    vit_reference = ClipEmbedder(VIT, device="cpu", threads=1)
    probes = probe_frames(4, height=480, width=640)
    vit_expected = vit_reference.embed_images(probes)
    rows, differences = [], []
    for backend, precision in [pair for pair in _pairs() if pair[0] != "torch"]:
        candidate = ClipEmbedder(ModelSpec.fixture(), device="cpu", backend=backend,
                                 precision=precision, threads=1, cache_dir=cache_dir)
        vit = ClipEmbedder(VIT, device="cpu", backend=backend, precision=precision,
                           threads=1, cache_dir=cache_dir)
        vit_cosine = float(np.min(row_cosines(vit_expected, vit.embed_images(probes))))
        cells = [f"{vit_cosine:.6f}"]
        agreements = []
        for frame_set in sets:
            embeddings = candidate.embed_images(frame_set.images)
            cells.append(f"{float(np.min(row_cosines(expected[frame_set.name], embeddings))):.6f}")
            agreements.append((frame_set.name, compare_decisions(
                bank, expected[frame_set.name], embeddings, frame_set.labels)))
        for name, agreement in agreements:
            cells.append(f"{100 * agreement.fraction:.1f} % / "
                         f"{100 * agreement.worst_recognizer_fraction:.1f} %")
            differences.append(f"- {backend} {precision}, {name} "
                               f"({len(agreement.differences)} decisions differ): "
                               f"{_margins(agreement)}")
        rows.append(f"| {backend} | {precision} | " + " | ".join(cells) + " |")
    return rows, differences


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    with tempfile.TemporaryDirectory(prefix="bench_encoders_") as folder:
        cache_dir = Path(folder)
        timing = (_timing_rows("ViT-B-32", VIT, cache_dir, quick=quick)
                  + _timing_rows("fixture (64 px)", ModelSpec.fixture(), cache_dir,
                                 quick=quick))
        parity, differences = _parity_rows(cache_dir)
    exports = _export_rows(VIT, "ViT-B-32") + _export_rows(ModelSpec.fixture(), "fixture")
    cpu = cpu_features()
    wanted = ("avx2", "avx512f", "avx512_vnni", "avx_vnni", "avx512_bf16", "amx_bf16", "amx_int8")
    present = [name for name in wanted if name in cpu.flags]
    header = " | ".join(f"{threads} thr, batch {batch}" for threads in THREADS
                        for batch in BATCHES)
    lines = [
        "## Image-encoder backends",
        "",
        f"CPU {cpu.describe()}, flags: {', '.join(present) or 'none of ' + str(wanted)}; int8 "
        f"weights here: {int8_scheme().describe()}. Encoder only (preprocessed 640x480 frames in, "
        "features out), median ms per call; in brackets the speed-up over torch fp32 at the same "
        "threads and batch, measured in this run. ViT-B-32 has random weights (same cost as "
        "pretrained). torch bf16 is the whole model in bfloat16; OpenVINO fp32 is "
        "`INFERENCE_PRECISION_HINT: f32` (what a CPU without AMX/VNNI gets at strict fp32), bf16 "
        "its bf16 hint (AMX here); int8 is dynamic per-channel int8 weights "
        "(onnxruntime.quantization), the rest at f32. The backends are timed round-robin (one "
        f"call each in turn, {QUICK_ROUNDS if quick else ROUNDS} rounds) so that load from other "
        "processes hits them alike; where other processes compete for the cores, two threads can "
        "be slower than one: the 1-thread columns are the steadier comparison.",
        "",
        f"| model | backend | precision | {header} |",
        "|---|---|---|" + "---|" * (len(THREADS) * len(BATCHES)),
        *timing,
        "",
        "Start-up: `ClipEmbedder(...)` with an empty cache (export + load + parity check) and "
        "with the cache filled by that first start (load + cache hit + parity check), against the "
        "torch backend's start; then the seconds of each export step.",
        "",
        "| model | backend | cold start s | cache-hit start s | torch start s |",
        "|---|---|---|---|---|",
        *exports,
        "",
        "Parity against torch fp32: the lowest embedding cosine on ViT-B-32 (4 probe frames), on "
        "the fixture model over the demo bag's 276 frames and the 300 D_eval images of all "
        "fixture tasks; and the per-frame decisions of all 12 fixture recognizers: frames where "
        "every recognizer decides as torch fp32 does / the lowest per-recognizer agreement.",
        "",
        "| backend | precision | ViT-B-32 cosine | demo bag cosine | D_eval cosine | demo bag "
        "decisions | D_eval decisions |",
        "|---|---|---|---|---|---|---|",
        *parity,
        "",
        "Decisions that differ (frame, recognizer, margin `score - threshold` with torch fp32 -> "
        "with the backend):",
        "",
        *differences,
        "",
        NOT_OFFERED,
    ]
    return "\n".join(lines) + "\n"
