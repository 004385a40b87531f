"""Benchmark section ``bundle``: the torch-free bundle's export time, size and peak memory."""

from __future__ import annotations

import subprocess
import sys
import tempfile
import textwrap
import time
from pathlib import Path

from clip_state_recognition.core.embedding import ClipEmbedder
from clip_state_recognition.core.encoders import backend_installed
from clip_state_recognition.serving.bundle_export import export_bundle
from clip_state_recognition.core.encoders.exported import cpu_supports_bf16
from clip_state_recognition.core.model_spec import ModelSpec

REPO_ROOT = Path(__file__).resolve().parents[2]
MEMORY_SCRIPT = textwrap.dedent("""
    import sys
    from clip_state_recognition.core.encoders.parity import probe_frames
    kind, where, backend, precision = sys.argv[1:5]
    if kind == "torch":
        from clip_state_recognition.core.embedding import ClipEmbedder
        from clip_state_recognition.core.model_spec import ModelSpec
        embedder = ClipEmbedder(ModelSpec(name="ViT-B-32", pretrained=None), device="cpu",
                                backend=backend, precision=precision, threads=1,
                                cache_dir=where)
    else:
        from clip_state_recognition.core.encoders.exported import BundleEmbedder
        embedder = BundleEmbedder(where, backend=backend, precision=precision, threads=1)
    for _ in range(2):
        embedder.embed_images(probe_frames(8, height=480, width=640))
    status = dict(line.split(":", 1) for line in open("/proc/self/status"))
    print(int(status["VmHWM"].split()[0]) // 1024, "torch" in sys.modules)
""")


def _memory_row(kind: str, where: Path, backend: str, precision: str) -> str:
    result = subprocess.run([sys.executable, "-c", MEMORY_SCRIPT, kind, str(where), backend,
                             precision], capture_output=True, text=True, check=True,
                            cwd=REPO_ROOT, timeout=600)
    peak, torch_loaded = result.stdout.split()
    label = "ClipEmbedder" if kind == "torch" else "BundleEmbedder"
    return (f"| {label} | {backend} {precision} | {int(peak)} | "
            f"{'yes' if torch_loaded == 'True' else 'no'} |")


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    del quick
    with tempfile.TemporaryDirectory(prefix="bench_bundle_") as folder:
        root = Path(folder)
        embedder = ClipEmbedder(ModelSpec(name="ViT-B-32", pretrained=None), device="cpu",
                                threads=1)
        start = time.perf_counter()
        export_bundle(embedder, [], root / "bundle", cache_dir=root / "cache")
        export_s = time.perf_counter() - start
        files = {path.name: path.stat().st_size for path in (root / "bundle").iterdir()}
        del embedder
        configs = [("torch", root / "cache", "torch", "fp32")]
        if backend_installed("onnxruntime"):
            configs += [("torch", root / "cache", "onnxruntime", "int8"),
                        ("bundle", root / "bundle", "onnxruntime", "fp32"),
                        ("bundle", root / "bundle", "onnxruntime", "int8")]
        if backend_installed("openvino"):
            configs += [("bundle", root / "bundle", "openvino", "fp32")]
            if cpu_supports_bf16():
                configs += [("bundle", root / "bundle", "openvino", "bf16")]
        rows = [_memory_row(*config) for config in configs]
    sizes = ", ".join(f"`{name}` {size / 1e6:.1f} MB" for name, size in sorted(files.items()))
    lines = [
        "## Torch-free encoder bundle",
        "",
        f"ViT-B-32 (random weights) bundle, exported in {export_s:.1f} s (ONNX fp32 export, "
        f"int8 quantisation, parity checks): {sizes}. A bundle for real recognizers adds "
        "their prompt embeddings (`text_embeddings.npz`, 2 KB per prompt at D=512).",
        "",
        "Peak resident memory of a fresh process that loads the embedder and embeds 8 "
        "640x480 frames twice, one thread:",
        "",
        "| embedder | backend | peak RSS MB | torch imported |",
        "|---|---|---|---|",
        *rows,
    ]
    return "\n".join(lines) + "\n"
