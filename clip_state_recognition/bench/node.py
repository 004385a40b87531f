"""Benchmark section ``node``: the live node against the bare encoder, over real DDS."""

from __future__ import annotations

import os
import statistics
import subprocess
import time
from collections.abc import Callable
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.bench.embedding import photo_like_frame
from clip_state_recognition.bench.node_runs import (NodeFleet, image_message,
                                                    measure_in_work_folder, model_arguments,
                                                    resident_mb, start_recognizer_node, stop_nodes,
                                                    write_recognizers)
from clip_state_recognition.core.model_spec import ModelSpec

INPUT_RATE_HZ = 30.0
SIZES = ((480, 640), (1080, 1920))


def _wait(predicate: Callable[..., bool], timeout: float) -> bool:
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        if predicate():
            return True
        time.sleep(0.005)
    return False


class _Bench(NodeFleet):
    """A :class:`NodeFleet` of one node, with its ``Bool`` output and its parameter service."""

    def __init__(self) -> None:
        super().__init__("bench_node_publisher", "bench", 1)
        self.bools: list[float] = []

    def watch_bool(self, topic: str) -> None:
        from rclpy.qos import DurabilityPolicy, QoSProfile, ReliabilityPolicy
        from std_msgs.msg import Bool

        latched = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL)
        self.node.create_subscription(
            Bool, topic, lambda message: self.bools.append(time.perf_counter()), latched)

    def publish(self, message: Any) -> float:
        """Publish ``message`` stamped now; the ``perf_counter`` it was sent at."""
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        sent = time.perf_counter()
        self.publishers[0].publish(message)
        return sent

    def set_recognizers(self, paths: list[Path]) -> None:
        from rcl_interfaces.msg import Parameter, ParameterType, ParameterValue
        from rcl_interfaces.srv import SetParameters

        client = self.node.create_client(SetParameters, "/bench_node_0/set_parameters")
        client.wait_for_service(timeout_sec=30)
        value = ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY,
                               string_array_value=[str(path) for path in paths])
        future = client.call_async(SetParameters.Request(
            parameters=[Parameter(name="recognizers", value=value)]))
        if not _wait(future.done, 600) or not future.result().results[0].successful:
            raise RuntimeError("the node refused the recognizers parameter")
        self.node.destroy_client(client)


def _start_node(bench: _Bench, spec: ModelSpec, recognizers: list[Path], log: Path
                ) -> subprocess.Popen[bytes]:
    return start_recognizer_node(
        [*model_arguments(spec, recognizers), "-r", "__node:=bench_node_0",
         "-p", f"image_topic:={bench.image_topic(0)}", "-p", "backend:=torch"], log)


def _wait_ready(bench: _Bench, process: subprocess.Popen, log: Path, timeout: float) -> None:
    if not _wait(lambda: bench.publishers[0].get_subscription_count() > 0
                 or process.poll() is not None, timeout):
        raise RuntimeError(f"the node did not subscribe within {timeout} s:\n"
                           f"{log.read_text(errors='replace')[-2000:]}")
    if process.poll() is not None:
        raise RuntimeError(f"the node exited ({process.returncode}):\n"
                           f"{log.read_text()[-2000:]}")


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
        sent = bench.publish(message)
        if _wait(lambda before=before: len(bench.bools) > before, 30):
            latencies.append(bench.bools[before] - sent)
        time.sleep(0.05)
    return latencies


def _memory(bench: _Bench, process: subprocess.Popen, message: Any, *, frames: int
            ) -> list[tuple[int, float]]:
    """(processed frames, RSS MB) samples while the node processes ``frames`` frames."""
    with bench.lock:
        start_index = len(bench.states[0])
    marks = sorted({frames // 10, frames // 2, frames})
    samples: list[tuple[int, float]] = []
    deadline = time.monotonic() + max(120.0, frames / 20)
    while time.monotonic() < deadline and marks:
        bench.publish(message)
        time.sleep(0.008)
        with bench.lock:
            processed = len(bench.states[0]) - start_index
        if processed >= marks[0]:
            samples.append((processed, resident_mb(process.pid)))
            marks.pop(0)
    return samples


def _throughput(bench: _Bench, process: subprocess.Popen, embedder: Any, *, seconds: float,
                rounds: int) -> tuple[list[str], float]:
    """Table rows node vs bare encoder per frame size, and the encoder's 640x480 rate."""
    rows = []
    vga_encoder = float("nan")
    for height, width in SIZES:
        rgb = photo_like_frame(height, width)
        message = image_message(rgb)
        bench.stream(0, process.pid, message, rate_hz=INPUT_RATE_HZ, seconds=2.0)
        samples = []
        for _ in range(rounds):
            rate, _, cpu = _encoder_fps(embedder, rgb, repeats=8)
            fps, cpu_ms = bench.stream(0, process.pid, message, rate_hz=INPUT_RATE_HZ,
                                       seconds=seconds / rounds)
            samples.append((rate, cpu * 1e3, fps, cpu_ms, fps / min(INPUT_RATE_HZ, rate)))
        encoder_rates, encoder_cpu, node_rates, node_cpu, ratios = zip(*samples)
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
            bench.stream(0, process.pid, message, rate_hz=rate_hz, seconds=1.5)
            fps, cpu_ms = bench.stream(0, process.pid, message, rate_hz=rate_hz,
                                       seconds=seconds / rounds)
            time.sleep(1.2)
            diagnostics = bench.status_values(0, lambda name, _: name.endswith(": input"))
            measured[label].append((fps, float(diagnostics.get("compute_median_ms", "nan")),
                                    float(diagnostics.get("score_median_ms", "nan")), cpu_ms))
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
        process = _start_node(bench, spec, sets["1"], log)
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
            _wait(lambda: len(bench.bools) > 0, 10)
            _, encoder_seconds, _ = _encoder_fps(embedder, vga_rgb, repeats=10)
            latencies = _latency(bench, vga, frames=10 if quick else 40)
        finally:
            vit_status = stop_nodes([process])[0]
        log = work / "node_tiny.log"
        process = _start_node(bench, tiny, write_recognizers(work / "tiny", tiny, 10), log)
        try:
            _wait_ready(bench, process, log, 300)
            memory = _memory(bench, process, vga, frames=1000 if quick else 5000)
        finally:
            tiny_status = stop_nodes([process])[0]
    finally:
        bench.close()
    one, fifty = marginal["1"], marginal["50"]
    median_ms = statistics.median(latencies) * 1e3 if latencies else float("nan")
    p95_ms = float(np.percentile(latencies, 95)) * 1e3 if latencies else float("nan")
    load = os.getloadavg()[0]
    lines = [
        "## Node",
        "",
        f"`state_recognizer` as a subprocess on {embedder.device}, torch fp32 (`backend:=torch`, "
        "the bare encoder's backend; the others: \"Node per encoder backend\"), "
        f"{torch.get_num_threads()} torch thread(s), ViT-B-32 with random weights, reliable image "
        "QoS, frames published by this process over Fast DDS with `config/fastdds_large_shm.xml` "
        "(whole frames through shared memory). Both processes share the machine's "
        f"{os.cpu_count()} cores (1-minute load average at the end: {load:.1f}); wall-clock rates "
        "depend on what else runs, CPU time per frame much less.",
        "",
        f"Throughput, 1 recognizer, frames published at {INPUT_RATE_HZ:.0f} Hz, {seconds:.0f} s "
        f"per size in {rounds} rounds, each timing the bare encoder (`ClipEmbedder.embed_image`, "
        "preprocessing included) and then the node, so that both see the same load; medians, "
        "ratio range in brackets. Ratio = node / min(input rate, encoder) (target >= 0.9). CPU "
        "ratio = encoder CPU ms per frame / node CPU ms per frame (every thread of the node "
        "process: DDS, decode, embed, scoring, publishing).",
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
        f"{len(latencies)} frames: median {median_ms:.1f} ms, p95 {p95_ms:.1f} ms; the encoder "
        f"alone takes {encoder_seconds * 1e3:.1f} ms (median), so the node adds "
        f"{median_ms - encoder_seconds * 1e3:.1f} ms (transport, decode, scoring, publication).",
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
