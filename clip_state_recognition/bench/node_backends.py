"""Benchmark section ``node_backends``: one node per encoder backend x precision at once."""

from __future__ import annotations

import os
import statistics
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path

from clip_state_recognition.bench.embedding import photo_like_frame
from clip_state_recognition.bench.node import INPUT_RATE_HZ, SIZES
from clip_state_recognition.bench.node_runs import (NodeFleet, fleet_inputs, image_message,
                                                    measure_in_work_folder, resident_mb,
                                                    stop_nodes, wait_until_subscribed)
from clip_state_recognition.core.encoders import backend_installed
from clip_state_recognition.core.encoders.cpu_features import cpu_features

CAPPED_SHARE = 0.95
"""A node processing this share of the input rate is limited by its input, not its encoder."""
DEFAULTS = "defaults"
"""The node with no encoder parameter: ``backend`` and ``precision`` ``auto``."""
START_TIMEOUT_S = 900.0
"""A first start exports and checks the tower."""


@dataclass(frozen=True)
class Variant:
    """One node configuration."""

    label: str
    parameters: tuple[str, ...]

    @property
    def reported(self) -> str:
        """What the node reports running unless it fell back (``""``: any, for the defaults)."""
        return "" if self.label == DEFAULTS else self.label.replace("bundle ", "bundle:", 1)


Measured = dict[tuple[str, tuple[int, int]], list[tuple[float, float]]]
"""Per node label and frame size, ``(frames/s, CPU ms per frame)`` of every round."""


def variants(bundle: Path | None) -> list[Variant]:
    """The node configurations available on this machine."""
    found = [Variant("torch fp32", ("backend:=torch", "precision:=fp32")),
             Variant(DEFAULTS, ())]
    if backend_installed("onnxruntime"):
        found += [Variant("onnxruntime fp32", ("backend:=onnxruntime", "precision:=fp32")),
                  Variant("onnxruntime int8", ("backend:=onnxruntime", "precision:=int8"))]
    if backend_installed("openvino"):
        from clip_state_recognition.core.encoders.exported import cpu_supports_bf16

        found.append(Variant("openvino fp32", ("backend:=openvino", "precision:=fp32")))
        if cpu_supports_bf16():
            found.append(Variant("openvino bf16", ("backend:=openvino", "precision:=bf16")))
    if bundle is not None:
        found.append(Variant("bundle onnxruntime fp32", (f"encoder_bundle:={bundle}",
                                                          "precision:=fp32")))
    return found


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    return measure_in_work_folder(partial(_run, quick=quick), prefix="bench_node_backends_")


def _run(work: Path, *, quick: bool) -> str:
    seconds = 6.0 if quick else 16.0
    rounds = 2 if quick else 3
    threads, spec, cache, recognizer = fleet_inputs(work)
    bundle = None
    if backend_installed("onnxruntime"):
        from clip_state_recognition.core.embedding import ClipEmbedder
        from clip_state_recognition.core.recognizer_file import load_recognizers
        from clip_state_recognition.serving.bundle_export import export_bundle

        embedder = ClipEmbedder(spec, device="cpu")
        recognizers, _ = load_recognizers([recognizer], expected_model=embedder.model_ref)
        bundle = work / "bundle"
        export_bundle(embedder, recognizers, bundle, precisions=("fp32",), cache_dir=cache)
        del embedder, recognizers
    configurations = variants(bundle)
    bench = NodeFleet("bench_backends_publisher", "bench", len(configurations))
    processes = [bench.start_node(index, spec, recognizer, threads=threads, cache=cache,
                                  parameters=variant.parameters, log=work / f"node_{index}.log")
                 for index, variant in enumerate(configurations)]
    measured: Measured = {}
    resident: list[float] = []
    running: list[str] = []
    try:
        wait_until_subscribed(bench.publishers, processes,
                              [variant.label for variant in configurations],
                              [work / f"node_{index}.log" for index in range(len(processes))],
                              timeout_s=START_TIMEOUT_S)
        for height, width in SIZES:
            message = image_message(photo_like_frame(height, width))
            for index, process in enumerate(processes):
                bench.stream(index, process.pid, message, rate_hz=INPUT_RATE_HZ, seconds=1.5)
            for _ in range(rounds):
                for index, process in enumerate(processes):
                    measured.setdefault((configurations[index].label, (height, width)), []).append(
                        bench.stream(index, process.pid, message, rate_hz=INPUT_RATE_HZ,
                                     seconds=seconds / rounds))
        time.sleep(1.5)
        for index, process in enumerate(processes):
            resident.append(resident_mb(process.pid))
            values = bench.status_values(index, lambda name, _: name.endswith(": model"))
            running.append(f"{values.get('backend', '?')} {values.get('precision', '?')}")
    finally:
        stop_nodes(processes)
        bench.close()
    return _report(configurations, measured, resident, running, threads=threads,
                   seconds=seconds, rounds=rounds)


@dataclass(frozen=True)
class _Row:
    """One node at one frame size: medians and ratios to the torch fp32 node."""

    fps: float
    fps_ratio: float
    cpu_ms: float
    cpu_ratio: float


def _row(measured: Measured, label: str, reference: str, size: tuple[int, int]) -> _Row:
    fps, cpu = (statistics.median(column) for column in zip(*measured[label, size]))
    base_fps, base_cpu = (statistics.median(column) for column in zip(*measured[reference, size]))
    return _Row(fps=fps, fps_ratio=fps / base_fps if base_fps else float("nan"), cpu_ms=cpu,
                cpu_ratio=cpu / base_cpu if base_cpu else float("nan"))


def _span(values: list[float], digits: int = 2) -> str:
    low, high = (f"{value:.{digits}f}" for value in (min(values), max(values)))
    return low if low == high else f"{low}-{high}"


def _size_label(size: tuple[int, int]) -> str:
    return f"{size[1]}x{size[0]}"


def _reading(configurations: list[Variant], rows: dict[tuple[str, tuple[int, int]], _Row],
             resident: list[float], running: list[str]) -> list[str]:
    """How to read the table, with this run's figures."""
    reference = configurations[0].label
    index_of = {variant.label: index for index, variant in enumerate(configurations)}
    kept = [variant.label for index, variant in enumerate(configurations)
            if running[index] == variant.reported or not variant.reported]
    lines = []
    fallbacks = [f"{variant.label} (running {running[index]})"
                 for index, variant in enumerate(configurations)
                 if variant.label not in kept]
    if fallbacks:
        lines.append(f"Not running what was asked (left out of what follows): "
                     f"{', '.join(fallbacks)}; the node's log says why.")
    strict = [label for label in ("onnxruntime fp32", "openvino fp32") if label in kept]
    if strict:
        picked = [rows[(label, size)] for label in strict for size in SIZES]
        lines.append(
            f"Reading it: at strict fp32 parity (identical decisions on the demo bag: see "
            f"\"Image-encoder backends\", and `test/ros/test_node_encoders.py` for onnxruntime "
            f"and the bundle) the {' and '.join(strict)} "
            f"{'nodes' if len(strict) > 1 else 'node'} processed "
            f"{_span([row.fps_ratio for row in picked])}x the frames of the torch fp32 node at "
            f"{_span([row.cpu_ratio for row in picked])}x its CPU per frame.")
    reduced = [label for label in ("openvino bf16", "onnxruntime int8") if label in kept]
    if reduced:
        per_variant = ", ".join(
            f"{label} " + " and ".join(f"{rows[(label, size)].fps_ratio:.2f}x at "
                                       f"{_size_label(size)}" for size in SIZES)
            for label in reduced)
        cpu = _span([rows[(label, size)].cpu_ratio for label in reduced for size in SIZES])
        lines.append(
            "Against the target of >= 3x the torch fp32 node's frames per second, the reduced "
            "precisions (they start only if the loaded recognizer decides as with torch fp32 "
            "on 99 % of the check frames; a fallback shows under running): "
            f"{per_variant}, at {cpu}x the CPU per frame.")
        for size in SIZES:
            capped = [label for label in reduced
                      if rows[(label, size)].fps >= CAPPED_SHARE * INPUT_RATE_HZ]
            if capped:
                picked = [rows[(label, size)] for label in capped]
                lines.append(
                    f"At {_size_label(size)} {' and '.join(capped)} "
                    f"{'reach' if len(capped) > 1 else 'reaches'} the "
                    f"{INPUT_RATE_HZ:.0f} Hz input ({_span([row.fps for row in picked], 1)} "
                    "frames/s), so the frame rate understates the headroom: the CPU per frame "
                    f"is {_span([1 / row.cpu_ratio for row in picked], 1)}x less than torch's.")
    torch_mb = resident[index_of[reference]]
    if DEFAULTS in index_of:
        index = index_of[DEFAULTS]
        lines.append(
            f"With its defaults (`backend` and `precision` `auto`: the fastest candidate this "
            f"CPU runs natively whose decisions hold, a reduced precision only at 1.1x the "
            f"fastest fp32 one) the node ran {running[index]}: "
            + " and ".join(f"{rows[(DEFAULTS, size)].fps_ratio:.2f}x the torch fp32 node's "
                           f"frames/s at {_size_label(size)}" for size in SIZES)
            + f", in {resident[index]:.0f} MB ({resident[index] / torch_mb:.2f}x the torch "
            "node's RSS).")
    exported = [resident[index] for label, index in index_of.items()
                if label not in (reference, DEFAULTS) and not label.startswith("bundle ")]
    memory = [f"Memory: the torch fp32 node {torch_mb:.0f} MB"]
    if exported:
        memory.append(f"the exported backends' nodes {min(exported):.0f} to "
                      f"{max(exported):.0f} MB ({min(exported) / torch_mb:.2f}-"
                      f"{max(exported) / torch_mb:.2f}x; torch stays in the child process "
                      "that prepared their encoder)")
    bundles = [index for label, index in index_of.items() if label.startswith("bundle ")]
    if bundles:
        memory.append(f"the torch-free bundle node {resident[bundles[0]]:.0f} MB "
                      f"({resident[bundles[0]] / torch_mb:.2f}x)")
    lines.append(", ".join(memory) + ".")
    return lines


def _report(configurations: list[Variant], measured: Measured, resident: list[float],
            running: list[str], *, threads: int, seconds: float, rounds: int) -> str:
    rows = {(variant.label, size): _row(measured, variant.label, configurations[0].label, size)
            for variant in configurations for size in SIZES}
    lines = [
        "## Node per encoder backend",
        "",
        "One `state_recognizer` process per backend x precision, all running at once, "
        f"`threads:={threads}`, ViT-B-32 random weights, 1 recognizer, rgb8 frames published at "
        f"{INPUT_RATE_HZ:.0f} Hz to one node at a time, round-robin, {seconds:.0f} s per node and "
        f"size in {rounds} rounds (medians). Ratios are to the torch fp32 node of the same run. "
        "CPU ms/frame: every thread of the node process per processed frame. Running: the backend "
        "the node reports in /diagnostics (a fallback shows as torch). This machine: "
        f"{cpu_features().describe()}, {os.cpu_count()} cores, {len(os.sched_getaffinity(0))} "
        f"usable by this process (1-minute load average at the end: {os.getloadavg()[0]:.1f}): "
        "frame rates move with other load on the machine, CPU per frame much less.",
        "",
        "| node | running | input | frames/s | x torch fp32 | CPU ms/frame | CPU x torch fp32 "
        "| RSS MB |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for index, variant in enumerate(configurations):
        for size in SIZES:
            row = rows[variant.label, size]
            lines.append(
                f"| {variant.label} | {running[index]} | {_size_label(size)} | {row.fps:.2f} | "
                f"{row.fps_ratio:.2f} | {row.cpu_ms:.1f} | {row.cpu_ratio:.2f} | "
                f"{resident[index]:.0f} |")
    reading = _reading(configurations, rows, resident, running)
    return "\n".join([*lines, "", "\n\n".join(reading)]) + "\n"
