"""Benchmark section ``embedding``: embedding throughput, OpenCV against PIL preprocessing."""

from __future__ import annotations

import functools
import statistics
import time
from collections.abc import Callable

import numpy as np
import open_clip
import torch
from open_clip.transform import PreprocessCfg, image_transform_v2
from PIL import Image

from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.preprocess import preprocess_batch

FRAME_SIZES = ((480, 640), (1080, 1920))


def median_seconds(action: Callable[[], object], *, repeats: int, warmup: int = 2) -> float:
    """Median wall seconds of ``repeats`` calls of ``action``, after ``warmup`` calls."""
    for _ in range(warmup):
        action()
    durations = []
    for _ in range(repeats):
        start = time.perf_counter()
        action()
        durations.append(time.perf_counter() - start)
    return statistics.median(durations)


def photo_like_frame(height: int, width: int, seed: int = 0) -> np.ndarray:
    """A photo-like frame: smooth gradients plus noise (content does not change the cost)."""
    rng = np.random.default_rng(seed)
    rows, cols = np.mgrid[0:height, 0:width].astype(np.float32)
    base = 128 + 90 * np.sin(cols[..., None] / width * np.array([3.0, 5.0, 7.0])
                             + rows[..., None] / height * np.array([4.0, 2.0, 6.0]))
    return np.clip(base + rng.normal(0, 8, base.shape), 0, 255).astype(np.uint8)


def _throughput_rows(label: str, embedder: ClipEmbedder, *, quick: bool) -> list[str]:
    rows = []
    frame = photo_like_frame(480, 640)
    for batch_size in (1, 8):
        batch = [frame] * batch_size
        repeats = (3 if quick else 15) if batch_size == 8 else (5 if quick else 30)
        seconds = median_seconds(functools.partial(embedder.embed_images, batch), repeats=repeats)
        rows.append(f"| {label} | {batch_size} | {seconds * 1e3:.1f} | "
                    f"{batch_size / seconds:.1f} |")
    return rows


def _preprocess_rows(embedder: ClipEmbedder, *, quick: bool) -> list[str]:
    reference = image_transform_v2(
        PreprocessCfg(**open_clip.get_model_preprocess_cfg(embedder.model)), is_train=False)
    rows = []
    for height, width in FRAME_SIZES:
        frame = photo_like_frame(height, width)
        repeats = 10 if quick else 60
        ours = median_seconds(
            functools.partial(preprocess_batch, [frame], embedder.preprocess_config),
            repeats=repeats)
        theirs = median_seconds(
            functools.partial(lambda image: reference(Image.fromarray(image)), frame),
            repeats=repeats)
        with torch.inference_mode():
            cosine = torch.nn.functional.cosine_similarity(
                embedder.model.encode_image(
                    torch.from_numpy(preprocess_batch([frame], embedder.preprocess_config))),
                embedder.model.encode_image(reference(Image.fromarray(frame))[None]))
        rows.append(f"| {width}x{height} | {ours * 1e3:.2f} | {theirs * 1e3:.2f} | "
                    f"{theirs / ours:.1f}x | {float(cosine[0]):.5f} |")
    return rows


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    tiny = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    vit = ClipEmbedder(ModelSpec(name="ViT-B-32", pretrained=None), device="cpu")
    lines = [
        "## Embedding",
        "",
        "`ClipEmbedder.embed_images` on 640x480 RGB frames, CPU, fp32, preprocessing "
        "included; median of repeated calls. ViT-B-32 has random weights here (same cost "
        "as pretrained ones).",
        "",
        "| model | batch | ms per call | frames/s |",
        "|---|---|---|---|",
        *_throughput_rows("tiny-random (32 px)", tiny, quick=quick),
        *_throughput_rows("ViT-B-32 (224 px)", vit, quick=quick),
        "",
        "Preprocessing one frame to ViT-B-32's 224x224 input: this package's OpenCV path vs "
        "open_clip's PIL transform (`Image.fromarray` included); cosine of the ViT-B-32 "
        "embeddings of the two results.",
        "",
        "| frame | OpenCV ms | open_clip PIL ms | speed-up | embedding cosine |",
        "|---|---|---|---|---|",
        *_preprocess_rows(vit, quick=quick),
    ]
    return "\n".join(lines) + "\n"
