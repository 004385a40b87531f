"""Benchmark section ``node``: the live node against the bare encoder, over real DDS.

Starts ``state_recognizer`` as a subprocess (from this source tree) and publishes
``sensor_msgs/Image`` frames to it from this process: throughput and CPU per frame against
:meth:`ClipEmbedder.embed_image` alone, the marginal cost of 50 recognizers, latency, and
resident memory over 5000 frames; the section's printed notes say how each is measured.
"""

from __future__ import annotations

import dataclasses
import os
import statistics
import subprocess
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.bench.embedding import photo_like_frame
from clip_state_recognition.bench.node_runs import (cpu_seconds, image_message,
                                                    measure_in_work_folder, model_arguments,
                                                    resident_mb, start_recognizer_node, stop_nodes,
                                                    write_recognizers)
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.ros.spinning_node import SpinningNode

INPUT_RATE_HZ = 30.0
SIZES = ((480, 640), (1080, 1920))
NODE = "/state_recognizer"


class _Bench(SpinningNode):
    """This process's rclpy side: a publisher, the node's outputs, a background executor."""

    def __init__(self) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        super().__init__("bench_node_publisher")
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                                  durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.publisher = self.node.create_publisher(Image, "/bench/image_raw", reliable)
        self.lock = threading.Lock()
        self.aggregates: list[tuple[float, int]] = []
        self.bools: list[float] = []
        self.diagnostics: list[Any] = []
        self.node.create_subscription(DiagnosticArray, f"{NODE}/states", self._on_aggregate,
                                      reliable)
        self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                      self.diagnostics.append, reliable)
        self._bool_subscription: Any = None

    def _on_aggregate(self, message: Any) -> None:
        with self.lock:
            self.aggregates.append((time.perf_counter(), message.header.stamp.sec * 10**9
                                    + message.header.stamp.nanosec))

    def watch_bool(self, topic: str) -> None:
        from std_msgs.msg import Bool

        if self._bool_subscription is not None:
            self.node.destroy_subscription(self._bool_subscription)
        self.bools = []
        self._bool_subscription = self.node.create_subscription(
            Bool, topic, lambda message: self.bools.append(time.perf_counter()), self.latched)

    def publish(self, message: Any, stamp_ns: int) -> float:
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(stamp_ns, 10**9)
        sent = time.perf_counter()
        self.publisher.publish(message)
        return sent

    def wait(self, predicate: Any, timeout: float) -> bool:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if predicate():
                return True
            time.sleep(0.005)
        return False

    def set_recognizers(self, paths: list[Path]) -> None:
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        client = self.node.create_client(SetParameters, f"{NODE}/set_parameters")
        client.wait_for_service(timeout_sec=30)
        value = ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY,
                               string_array_value=[str(path) for path in paths])
        future = client.call_async(SetParameters.Request(
            parameters=[Parameter(name="recognizers", value=value)]))
        if not self.wait(future.done, 600) or not future.result().results[0].successful:
            raise RuntimeError("the node refused the recognizers parameter")
        self.node.destroy_client(client)

    def last_input_diagnostics(self) -> dict[str, str]:
        for array in reversed(list(self.diagnostics)):
            for status in array.status:
                if status.name.endswith(": input"):
                    return {pair.key: pair.value for pair in status.values}
        return {}


def _start_node(spec: ModelSpec, recognizers: list[Path], log: Path
                ) -> subprocess.Popen[bytes]:
    return start_recognizer_node(
        [*model_arguments(spec, recognizers), "-p", "image_topic:=/bench/image_raw",
         "-p", "backend:=torch"], log)


def _wait_ready(bench: _Bench, process: subprocess.Popen, log: Path, timeout: float) -> None:
    if not bench.wait(lambda: bench.publisher.get_subscription_count() > 0
                      or process.poll() is not None, timeout):
        raise RuntimeError(f"the node did not subscribe within {timeout} s:\n"
                           f"{log.read_text(errors='replace')[-2000:]}")
    if process.poll() is not None:
        raise RuntimeError(f"the node exited ({process.returncode}):\n"
                           f"{log.read_text()[-2000:]}")


@dataclasses.dataclass(frozen=True)
class _Stream:
    """What the node did while frames were streamed to it."""

    processed_fps: float
    processed: int
    node_cpu_s: float

    @property
    def cpu_ms_per_frame(self) -> float:
        return 1e3 * self.node_cpu_s / self.processed if self.processed else float("nan")


def _stream(bench: _Bench, process: subprocess.Popen, message: Any, *, rate_hz: float,
            seconds: float) -> _Stream:
    """Publish at ``rate_hz`` for ``seconds``; what the node processed meanwhile."""
    with bench.lock:
        start_index = len(bench.aggregates)
    cpu_before = cpu_seconds(process.pid)
    period = 1.0 / rate_hz
    begin = time.perf_counter()
    count = 0
    while time.perf_counter() - begin < seconds:
        bench.publish(message, time.time_ns())
        count += 1
        time.sleep(max(0.0, begin + count * period - time.perf_counter()))
    bench.wait(lambda: False, 1.0)
    cpu = cpu_seconds(process.pid) - cpu_before
    with bench.lock:
        window = bench.aggregates[start_index:]
    fps = (len(window) - 1) / (window[-1][0] - window[0][0]) if len(window) >= 2 else 0.0
    return _Stream(processed_fps=fps, processed=len(window), node_cpu_s=cpu)


def _encoder_fps(embedder: Any, rgb: np.ndarray, *, repeats: int
                 ) -> tuple[float, float, float]:
    """(frames/s, median wall seconds, median CPU seconds) of ``embed_image`` alone."""
    for _ in range(2):
        embedder.embed_image(rgb)
    durations, cpu = [], []
    for _ in range(repeats):
        start, start_cpu = time.perf_counter(), time.thread_time()
        embedder.embed_image(rgb)
        durations.append(time.perf_counter() - start)
        cpu.append(time.thread_time() - start_cpu)
    median = statistics.median(durations)
    return 1.0 / median, median, statistics.median(cpu)


def _latency(bench: _Bench, message: Any, *, frames: int) -> list[float]:
    """Seconds from publish to Bool receipt, one frame in flight at a time."""
    latencies = []
    for _ in range(frames):
        before = len(bench.bools)
        sent = bench.publish(message, time.time_ns())
        if bench.wait(lambda before=before: len(bench.bools) > before, 30):
            latencies.append(bench.bools[before] - sent)
        bench.wait(lambda: False, 0.05)
    return latencies


def _memory(bench: _Bench, process: subprocess.Popen, message: Any, *, frames: int
            ) -> list[tuple[int, float]]:
    """(processed frames, RSS MB) samples while the node processes ``frames`` frames."""
    with bench.lock:
        start_index = len(bench.aggregates)
    marks = sorted({frames // 10, frames // 2, frames})
    samples: list[tuple[int, float]] = []
    deadline = time.monotonic() + max(120.0, frames / 20)
    while time.monotonic() < deadline and marks:
        bench.publish(message, time.time_ns())
        time.sleep(0.008)
        with bench.lock:
            processed = len(bench.aggregates) - start_index
        if processed >= marks[0]:
            samples.append((processed, resident_mb(process.pid)))
            marks.pop(0)
    return samples


def _percentile(values: list[float], q: float) -> float:
    return float(np.percentile(np.array(values), q)) if values else float("nan")


def _throughput(bench: _Bench, process: subprocess.Popen, embedder: Any, *, seconds: float,
                rounds: int) -> tuple[list[str], float]:
    """Table rows node vs bare encoder per frame size, and the encoder's 640x480 rate."""
    rows = []
    vga_encoder = float("nan")
    for height, width in SIZES:
        rgb = photo_like_frame(height, width)
        message = image_message(rgb)
        _stream(bench, process, message, rate_hz=INPUT_RATE_HZ, seconds=2.0)
        encoder_rates, encoder_cpu, node_rates, node_cpu, ratios = [], [], [], [], []
        for _ in range(rounds):
            rate, _, cpu = _encoder_fps(embedder, rgb, repeats=8)
            stream = _stream(bench, process, message, rate_hz=INPUT_RATE_HZ,
                             seconds=seconds / rounds)
            encoder_rates.append(rate)
            encoder_cpu.append(cpu * 1e3)
            node_rates.append(stream.processed_fps)
            node_cpu.append(stream.cpu_ms_per_frame)
            ratios.append(stream.processed_fps / min(INPUT_RATE_HZ, rate))
        if (height, width) == (480, 640):
            vga_encoder = statistics.median(encoder_rates)
        median_encoder_cpu = statistics.median(encoder_cpu)
        median_node_cpu = statistics.median(node_cpu)
        rows.append(f"| {width}x{height} rgb8 | {statistics.median(encoder_rates):.2f} | "
                    f"{statistics.median(node_rates):.2f} | {statistics.median(ratios):.3f} "
                    f"({min(ratios):.2f}-{max(ratios):.2f}) | {median_encoder_cpu:.1f} | "
                    f"{median_node_cpu:.1f} | {median_encoder_cpu / median_node_cpu:.3f} |")
    return rows, vga_encoder


def _marginal(bench: _Bench, process: subprocess.Popen, message: Any,
              sets: dict[str, list[Path]], *, rate_hz: float, seconds: float, rounds: int
              ) -> dict[str, tuple[float, float, float, float]]:
    """Per recognizer count: medians of processed fps, compute ms, score ms, CPU ms/frame."""
    measured: dict[str, list[tuple[float, float, float, float]]] = {key: [] for key in sets}
    for _ in range(rounds):
        for label, paths in sets.items():
            bench.set_recognizers(paths)
            _stream(bench, process, message, rate_hz=rate_hz, seconds=1.5)
            stream = _stream(bench, process, message, rate_hz=rate_hz,
                             seconds=seconds / rounds)
            bench.wait(lambda: False, 1.2)
            diagnostics = bench.last_input_diagnostics()
            measured[label].append((stream.processed_fps,
                                    float(diagnostics.get("compute_median_ms", "nan")),
                                    float(diagnostics.get("score_median_ms", "nan")),
                                    stream.cpu_ms_per_frame))
    return {label: tuple(statistics.median(column) for column in zip(*values))
            for label, values in measured.items()}


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    return measure_in_work_folder(partial(_run, quick=quick), prefix="bench_node_")


def _run(work: Path, *, quick: bool) -> str:
    import torch

    from clip_state_recognition.core.embedding import ClipEmbedder

    threads = int(os.environ.get("OMP_NUM_THREADS", "0") or 0)
    if threads:
        torch.set_num_threads(threads)
    seconds = 8.0 if quick else 24.0
    rounds = 2 if quick else 4
    spec = ModelSpec(name="ViT-B-32", pretrained=None)
    tiny = ModelSpec.tiny_random()
    sets = {"1": write_recognizers(work / "one", spec, 1),
            "50": write_recognizers(work / "fifty", spec, 50)}
    embedder = ClipEmbedder(spec, device="auto")
    bench = _Bench()
    try:
        log = work / "node_vit.log"
        process = _start_node(spec, sets["1"], log)
        try:
            _wait_ready(bench, process, log, 300)
            rows, vga_encoder = _throughput(bench, process, embedder, seconds=seconds,
                                            rounds=rounds)
            vga_rgb = photo_like_frame(480, 640)
            vga = image_message(vga_rgb)
            flood_hz = min(200.0, max(INPUT_RATE_HZ, 2 * vga_encoder))
            marginal = _marginal(bench, process, vga, sets, rate_hz=flood_hz,
                                 seconds=seconds, rounds=rounds)
            bench.set_recognizers(sets["1"])
            bench.watch_bool(f"/state/{sets['1'][0].stem}")
            bench.wait(lambda: len(bench.bools) > 0, 10)
            _, encoder_seconds, _ = _encoder_fps(embedder, vga_rgb, repeats=10)
            latencies = _latency(bench, vga, frames=10 if quick else 40)
        finally:
            vit_status = stop_nodes([process])[0]
        log = work / "node_tiny.log"
        process = _start_node(tiny, write_recognizers(work / "tiny", tiny, 10), log)
        try:
            _wait_ready(bench, process, log, 300)
            memory = _memory(bench, process, vga, frames=1000 if quick else 5000)
        finally:
            tiny_status = stop_nodes([process])[0]
    finally:
        bench.close()
    one, fifty = marginal["1"], marginal["50"]
    median_ms = statistics.median(latencies) * 1e3 if latencies else float("nan")
    load = os.getloadavg()[0]
    lines = [
        "## Node",
        "",
        f"`state_recognizer` as a subprocess on {embedder.device}, torch fp32 "
        "(`backend:=torch`, the bare encoder's backend; the others: \"Node per encoder "
        f"backend\"), {torch.get_num_threads()} torch thread(s), ViT-B-32 with random weights, "
        "reliable image QoS, frames published by this process over Fast DDS with "
        "`config/fastdds_large_shm.xml` (whole frames through shared memory). Both "
        f"processes share the machine's {os.cpu_count()} cores (1-minute load average at "
        f"the end: {load:.1f}); wall-clock rates depend on what else runs, CPU time per "
        "frame much less.",
        "",
        f"Throughput, 1 recognizer, frames published at {INPUT_RATE_HZ:.0f} Hz, "
        f"{seconds:.0f} s per size in {rounds} rounds, each timing the bare encoder "
        "(`ClipEmbedder.embed_image`, preprocessing included) and then the node, so that "
        "both see the same load; medians, ratio range in brackets. Ratio = node / "
        "min(input rate, encoder) (target >= 0.9). CPU ratio = encoder CPU ms per frame / "
        "node CPU ms per frame (every thread of the node process: DDS, decode, embed, "
        "scoring, publishing).",
        "",
        "| input | encoder frames/s | node frames/s | ratio | encoder CPU ms/frame | "
        "node CPU ms/frame | CPU ratio |",
        "|---|---|---|---|---|---|---|",
        *rows,
        "",
        f"Marginal cost of recognizers: 640x480 published at {flood_hz:.0f} Hz (more than "
        "the node takes), 1 recognizer vs 50 (the 10 shipped prompt sets, renamed: 200 "
        "unique prompts), switched at run time by the `recognizers` parameter, "
        f"alternating over {rounds} rounds; medians. Score ms is the node's own time to "
        "score every recognizer (one matrix product) and apply the stability filters.",
        "",
        "| recognizers | processed frames/s | node compute ms/frame | score ms/frame | "
        "node CPU ms/frame |",
        "|---|---|---|---|---|",
        *[f"| {label} | {fps:.2f} | {compute:.1f} | {score:.3f} | {cpu:.1f} |"
          for label, (fps, compute, score, cpu) in marginal.items()],
        "",
        f"50 vs 1: processed rate {100 * (fifty[0] / one[0] - 1):+.1f} %, node CPU per "
        f"frame {100 * (fifty[3] / one[3] - 1):+.1f} %, scoring "
        f"{fifty[2] - one[2]:+.3f} ms of {fifty[1]:.1f} ms compute "
        f"({100 * (fifty[2] - one[2]) / fifty[1]:+.2f} %) (target within 5 %).",
        "",
        f"Latency from `publish()` to `Bool` receipt, 640x480, one frame in flight, "
        f"{len(latencies)} frames: median {median_ms:.1f} ms, p95 "
        f"{_percentile(latencies, 95) * 1e3:.1f} ms; the encoder alone takes "
        f"{encoder_seconds * 1e3:.1f} ms (median), so the node adds "
        f"{median_ms - encoder_seconds * 1e3:.1f} ms (transport, decode, scoring, "
        "publication).",
        "",
        "Node resident memory (tiny model, 10 recognizers, 640x480 frames as fast as it "
        "takes them):",
        "",
        "| frames processed | RSS MB |",
        "|---|---|",
        *[f"| {count} | {rss:.1f} |" for count, rss in memory],
        "",
    ]
    if len(memory) >= 2:
        lines.append(f"Growth from {memory[0][0]} to {memory[-1][0]} frames: "
                     f"{memory[-1][1] - memory[0][1]:+.1f} MB.")
    lines.append(f"Exit status after SIGTERM: {vit_status} (ViT-B-32 node), "
                 f"{tiny_status} (tiny node).")
    return "\n".join(lines) + "\n"
