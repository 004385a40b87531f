"""Benchmark section ``node_reuse``: what a frame that did not change costs the node.

Two ``state_recognizer`` processes, ViT-B-32 (random weights), one recognizer, the same
encoder defaults (``backend`` and ``precision`` ``auto``) and ``threads``; one with frame reuse
at its defaults (``reuse_threshold`` 0.4, ``reuse_max_age_s`` 2), one with it off. Each gets,
one node at a time and in turn over the rounds, 640x480 and 1920x1080 rgb8 frames at 30 Hz
of two kinds: a *moving* scene (a different rendered room every message) and a *static* one
(one rendered room), both with fresh sensor noise of sigma 4 grey levels on every message.
Measured per node and scene: CPU-seconds per second of stream (every thread of its
process), frames published per second, and the share of frames the node reports reused
(``frames_reused`` in ``/diagnostics``). A third process only takes the same frames and
drops them (reliable, history depth 2, as the node subscribes): its CPU is the floor that
transport and rclpy put under any node at that frame size and rate.
"""

from __future__ import annotations

import os
import threading
import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.bench.node import INPUT_RATE_HZ, SIZES
from clip_state_recognition.bench.node_runs import (cpu_seconds, image_message,
                                                    measure_in_work_folder, model_arguments,
                                                    start_bare_subscriber,
                                                    start_recognizer_node, stop_nodes,
                                                    wait_until_subscribed, write_recognizers)
from clip_state_recognition.core.encoders import default_threads
from clip_state_recognition.core.encoders.cpu_features import cpu_features
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.fixture.families import FAMILIES, render_frame
from clip_state_recognition.ros.spinning_node import SpinningNode

NOISE_SIGMA = 4.0
VARIANTS = (("reuse on (defaults)", ()), ("reuse off", ("reuse_threshold:=0.0",)))
BARE = "bare subscriber"
START_TIMEOUT_S = 900.0
MESSAGES_PER_KIND = 12
"""Distinct messages prepared per scene kind and size (published in a cycle)."""


class _Bench(SpinningNode):
    """A publisher per node and a counter of each node's ``~/states`` messages."""

    def __init__(self, count: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        super().__init__("bench_reuse_publisher")
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.publishers = [self.node.create_publisher(Image, f"/reuse_{index}/image_raw",
                                                      reliable) for index in range(count)]
        self.published = [0] * count
        self.diagnostics: list[Any] = []
        for index in range(count):
            self.node.create_subscription(DiagnosticArray, f"/reuse_node_{index}/states",
                                          partial(self._count, index), reliable)
        self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                      self.diagnostics.append, reliable)

    def _count(self, index: int, message: Any) -> None:  # counted, not read
        with self.lock:
            self.published[index] += 1

    def counters(self, index: int) -> tuple[int, int]:
        """The node's latest ``(frames_processed, frames_reused)`` from ``/diagnostics``."""
        for array in reversed(list(self.diagnostics)):
            for status in array.status:
                if status.name.startswith(f"reuse_node_{index}:") and any(
                        pair.key == "frames_reused" for pair in status.values):
                    values = {pair.key: pair.value for pair in status.values}
                    return int(values["frames_processed"]), int(values["frames_reused"])
        return 0, 0


def _messages(height: int, width: int, *, static: bool) -> list[Any]:
    """Rendered rooms: one scene again (static) or a different scene every message."""
    rng = np.random.default_rng(7)
    frames = []
    for index in range(MESSAGES_PER_KIND):
        chosen = 0 if static else index
        base = render_frame(FAMILIES[chosen % len(FAMILIES)], chosen % 2 == 0, seed=chosen,
                            width=width, height=height).astype(np.float32)
        noisy = np.round(base + rng.normal(0, NOISE_SIGMA, base.shape))
        frames.append(image_message(np.clip(noisy, 0, 255).astype(np.uint8)))
    return frames


def _stream(bench: _Bench, index: int, pid: int, messages: list[Any], *, seconds: float
            ) -> tuple[float, float, float]:
    """(CPU-seconds per second, published states per second, reused share) of one stream."""
    time.sleep(2.5)  # a /diagnostics period, so the counters read before are current
    processed_before, reused_before = bench.counters(index)
    with bench.lock:
        published_before = bench.published[index]
    cpu_before, begin = cpu_seconds(pid), time.perf_counter()
    period, count = 1.0 / INPUT_RATE_HZ, 0
    while time.perf_counter() - begin < seconds:
        message = messages[count % len(messages)]
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        bench.publishers[index].publish(message)
        count += 1
        time.sleep(max(0.0, begin + count * period - time.perf_counter()))
    elapsed = time.perf_counter() - begin
    cpu = cpu_seconds(pid) - cpu_before
    time.sleep(2.5)
    processed_after, reused_after = bench.counters(index)
    with bench.lock:
        published = bench.published[index] - published_before
    processed = max(processed_after - processed_before, 1)
    return cpu / elapsed, published / elapsed, (reused_after - reused_before) / processed


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    return measure_in_work_folder(partial(_run, quick=quick), prefix="bench_node_reuse_")


def _run(work: Path, *, quick: bool) -> str:
    seconds = 6.0 if quick else 12.0
    rounds = 1 if quick else 2
    threads = int(os.environ.get("CLIP_STATE_BENCH_THREADS", "0") or 0) or default_threads()
    spec = ModelSpec(name="ViT-B-32", pretrained=None)
    cache = Path(os.environ.get("CLIP_STATE_CACHE_DIR") or work / "cache")
    recognizer = write_recognizers(work / "one", spec, 1)[0]
    bench = _Bench(len(VARIANTS) + 1)
    processes = []
    for index, (_, extra) in enumerate(VARIANTS):
        arguments = [*model_arguments(spec, [recognizer]), "-r", f"__node:=reuse_node_{index}",
                     "-p", f"image_topic:=/reuse_{index}/image_raw", "-p", f"threads:={threads}",
                     "-p", f"encoder_cache_dir:={cache}", "-p", "device:=cpu",
                     "-p", "reuse_threshold:=0.4"]
        for parameter in extra:
            arguments += ["-p", parameter]
        processes.append(start_recognizer_node(arguments, work / f"node_{index}.log"))
    processes.append(start_bare_subscriber(f"/reuse_{len(VARIANTS)}/image_raw",
                                           work / f"node_{len(VARIANTS)}.log"))
    labels = [label for label, _ in VARIANTS] + [BARE]
    rows = []
    try:
        wait_until_subscribed(bench.publishers, processes, labels,
                              [work / f"node_{index}.log" for index in range(len(processes))],
                              timeout_s=START_TIMEOUT_S)
        for height, width in SIZES:
            kinds = {kind: _messages(height, width, static=kind == "static")
                     for kind in ("moving", "static")}
            results: dict[tuple[int, str], list[tuple[float, float, float]]] = {}
            for _ in range(rounds):
                for kind, messages in kinds.items():
                    for index, process in enumerate(processes):
                        results.setdefault((index, kind), []).append(
                            _stream(bench, index, process.pid, messages, seconds=seconds))
            moving_on = float(np.median([item[0] for item in results[0, "moving"]]))
            for (index, kind), values in sorted(results.items()):
                cpu, fps, reused = (float(np.median([item[axis] for item in values]))
                                    for axis in range(3))
                bare = labels[index] == BARE
                rows.append(f"| {width}x{height} | {labels[index]} | {kind} | {cpu:.3f} "
                            f"({cpu / moving_on:.0%} of moving, reuse on) | "
                            f"{'-' if bare else f'{fps:.1f}'} | "
                            f"{'-' if bare else f'{reused:.0%}'} |")
    finally:
        stop_nodes(processes)
        bench.close()
    return "\n".join([
        "## Node on frames that did not change (frame reuse)", "",
        f"Measured on {cpu_features().describe()}. " + (__doc__ or "").split("\n\n", 1)[1]
        .replace("\n", " ").strip(), "",
        f"{threads} encoder thread(s), {rounds} round(s) of {seconds:g} s per node, scene and "
        "size; medians over the rounds.", "",
        "| frame | node | scene | CPU-s per s | states per s | reused |",
        "|---|---|---|---|---|---|", *rows])
