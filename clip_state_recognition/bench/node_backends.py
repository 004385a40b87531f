"""Benchmark section ``node_backends``: the node on every image-encoder backend, side by side.

One ``state_recognizer`` process per backend x precision available here (torch fp32,
onnxruntime fp32/int8, openvino fp32/bf16 where the CPU has bf16, and the torch-free bundle
on onnxruntime fp32), all started at once on their own image topics with the same
``threads``, ViT-B-32 with random weights (same cost as pretrained) and one recognizer. Frames
(640x480 and 1920x1080 rgb8, published at 30 Hz) go to one node at a time, round-robin over
the rounds, so that every node sees the same machine load. Measures each node's processed
frames per second and CPU time per processed frame (every thread of its process), as ratios
to the torch fp32 node of the same run, its resident memory after the stream, and which
backend it reports running in ``/diagnostics`` (a node whose backend failed parity runs
torch fp32 and says so). Exports go to a fresh cache unless ``CLIP_STATE_CACHE_DIR`` names
one (start-up is not measured here).
"""

from __future__ import annotations

import os
import statistics
import subprocess
import sys
import tempfile
import threading
import time
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.bench.embedding import photo_like_frame
from clip_state_recognition.bench.node import (DDS_PROFILE, INPUT_RATE_HZ, REPO, SIZES,
                                               _cpu_seconds, _resident_mb, _write_recognizers)
from clip_state_recognition.core.encoders import backend_installed, default_threads
from clip_state_recognition.core.image_decode import encode_image_fields
from clip_state_recognition.core.model_spec import ModelSpec

START_TIMEOUT_S = 900.0
"""First start exports and checks the tower (a minute or two per backend here)."""


@dataclass(frozen=True)
class Variant:
    """One node configuration."""

    label: str
    parameters: tuple[str, ...]


@dataclass
class _Measured:
    fps: list[float]
    cpu_ms: list[float]


def variants(bundle: Path | None) -> list[Variant]:
    """The backend x precision configurations available on this machine."""
    found = [Variant("torch fp32", ("backend:=torch", "precision:=fp32"))]
    if backend_installed("onnxruntime"):
        found += [Variant("onnxruntime fp32", ("backend:=onnxruntime", "precision:=fp32")),
                  Variant("onnxruntime int8", ("backend:=onnxruntime", "precision:=int8"))]
    if backend_installed("openvino"):
        from clip_state_recognition.core.encoders.openvino_encoder import cpu_supports_bf16

        found.append(Variant("openvino fp32", ("backend:=openvino", "precision:=fp32")))
        if cpu_supports_bf16():
            found.append(Variant("openvino bf16", ("backend:=openvino", "precision:=bf16")))
    if bundle is not None:
        found.append(Variant("bundle onnxruntime fp32", (f"encoder_bundle:={bundle}",
                                                          "precision:=fp32")))
    return found


class _Bench:
    """A publisher per node topic and a subscriber to each node's ``~/states``."""

    def __init__(self, count: int) -> None:
        import rclpy
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.executors import SingleThreadedExecutor
        from rclpy.node import Node
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        self.rclpy = rclpy
        self.context = rclpy.Context()
        rclpy.init(context=self.context)
        self.node = Node("bench_backends_publisher", context=self.context)
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.publishers = [self.node.create_publisher(Image, f"/bench_{index}/image_raw",
                                                      reliable) for index in range(count)]
        self.processed: list[list[float]] = [[] for _ in range(count)]
        self.diagnostics: list[Any] = []
        for index in range(count):
            self.node.create_subscription(DiagnosticArray, f"/bench_node_{index}/states",
                                          self._states_callback(index), reliable)
        self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                      self.diagnostics.append, reliable)
        self.executor = SingleThreadedExecutor(context=self.context)
        self.executor.add_node(self.node)
        self._thread = threading.Thread(target=self._spin, daemon=True)
        self._thread.start()

    def _spin(self) -> None:
        while self.context.ok():
            try:
                self.executor.spin_once(timeout_sec=0.05)
            except Exception:  # noqa: BLE001 - shutting down
                return

    def _states_callback(self, index: int) -> Any:
        def on_states(message: Any) -> None:  # noqa: ARG001 - counted, not read
            with self.lock:
                self.processed[index].append(time.perf_counter())

        return on_states

    def model_values(self, index: int) -> dict[str, str]:
        for array in reversed(list(self.diagnostics)):
            for status in array.status:
                if status.name == f"bench_node_{index}: model":
                    return {pair.key: pair.value for pair in status.values}
        return {}

    def close(self) -> None:
        self.node.destroy_node()
        self.rclpy.try_shutdown(context=self.context)
        self._thread.join(timeout=5)


def _start(index: int, variant: Variant, spec: ModelSpec, recognizer: Path, *, threads: int,
           cache: Path, log: Path) -> subprocess.Popen[bytes]:
    arguments = ["-r", f"__node:=bench_node_{index}",
                 "-p", f"image_topic:=/bench_{index}/image_raw",
                 "-p", "image_reliability:=reliable", "-p", f"recognizers:=['{recognizer}']",
                 "-p", f"model_name:={spec.name}", "-p", "model_pretrained:=none",
                 "-p", f"threads:={threads}", "-p", f"encoder_cache_dir:={cache}",
                 "-p", "device:=cpu"]
    for parameter in variant.parameters:
        arguments += ["-p", parameter]
    env = {**os.environ, "PYTHONPATH": os.pathsep.join(
        [str(REPO)] + [p for p in [os.environ.get("PYTHONPATH")] if p])}
    with open(log, "wb") as output:
        return subprocess.Popen(
            [sys.executable, "-m", "clip_state_recognition.ros.state_recognizer_node",
             "--ros-args", *arguments], env=env, stdout=output, stderr=subprocess.STDOUT)


def _stream(bench: _Bench, index: int, pid: int, message: Any, *, seconds: float
            ) -> tuple[float, float]:
    """Publish to node ``index`` at the input rate; (processed fps, CPU ms per frame)."""
    with bench.lock:
        first = len(bench.processed[index])
    cpu_before = _cpu_seconds(pid)
    period = 1.0 / INPUT_RATE_HZ
    begin = time.perf_counter()
    count = 0
    while time.perf_counter() - begin < seconds:
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        bench.publishers[index].publish(message)
        count += 1
        time.sleep(max(0.0, begin + count * period - time.perf_counter()))
    time.sleep(1.0)
    cpu = _cpu_seconds(pid) - cpu_before
    with bench.lock:
        window = bench.processed[index][first:]
    fps = (len(window) - 1) / (window[-1] - window[0]) if len(window) >= 2 else 0.0
    return fps, (1e3 * cpu / len(window) if window else float("nan"))


def _export_bundle(spec: ModelSpec, recognizer: Path, folder: Path, cache: Path) -> Path:
    from clip_state_recognition.usecases.bundle_export import export_bundle
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.core.recognizer_file import load_recognizers

    embedder = ClipEmbedder(spec, device="cpu")
    recognizers, _ = load_recognizers([recognizer], expected_model=embedder.model_ref)
    export_bundle(embedder, recognizers, folder, precisions=("fp32",), cache_dir=cache)
    return folder


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for variable in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        os.environ.setdefault(variable, str(DDS_PROFILE))
    seconds = 6.0 if quick else 16.0
    rounds = 2 if quick else 3
    threads = int(os.environ.get("CLIP_STATE_BENCH_THREADS", "0") or 0) or default_threads()
    spec = ModelSpec(name="ViT-B-32", pretrained=None)
    work = Path(tempfile.mkdtemp(prefix="bench_node_backends_"))
    cache = Path(os.environ.get("CLIP_STATE_CACHE_DIR") or work / "cache")
    recognizer = _write_recognizers(work / "one", spec, 1)[0]
    bundle = _export_bundle(spec, recognizer, work / "bundle", cache) if backend_installed(
        "onnxruntime") else None
    configurations = variants(bundle)
    bench = _Bench(len(configurations))
    processes = [_start(index, variant, spec, recognizer, threads=threads, cache=cache,
                        log=work / f"node_{index}.log")
                 for index, variant in enumerate(configurations)]
    measured = {(label.label, size): _Measured([], []) for label in configurations
                for size in SIZES}
    resident: list[float] = []
    running: list[str] = []
    try:
        deadline = time.monotonic() + START_TIMEOUT_S
        for index, process in enumerate(processes):
            while bench.publishers[index].get_subscription_count() < 1:
                if process.poll() is not None or time.monotonic() > deadline:
                    log = (work / f"node_{index}.log").read_text(errors="replace")
                    raise RuntimeError(f"node {configurations[index].label} did not come up:"
                                       f"\n{log[-2000:]}")
                time.sleep(0.2)
        for height, width in SIZES:
            message = _image(photo_like_frame(height, width))
            for index, process in enumerate(processes):
                _stream(bench, index, process.pid, message, seconds=1.5)
            for _ in range(rounds):
                for index, process in enumerate(processes):
                    fps, cpu_ms = _stream(bench, index, process.pid, message,
                                          seconds=seconds / rounds)
                    entry = measured[(configurations[index].label, (height, width))]
                    entry.fps.append(fps)
                    entry.cpu_ms.append(cpu_ms)
        time.sleep(1.5)
        for index, process in enumerate(processes):
            resident.append(_resident_mb(process.pid))
            values = bench.model_values(index)
            running.append(f"{values.get('backend', '?')} {values.get('precision', '?')}")
    finally:
        for process in processes:
            process.terminate()
        for process in processes:
            try:
                process.wait(timeout=30)
            except subprocess.TimeoutExpired:
                process.kill()
        bench.close()
    return _report(configurations, measured, resident, running, threads=threads,
                   seconds=seconds, rounds=rounds)


def _image(rgb: np.ndarray) -> Any:
    from sensor_msgs.msg import Image

    message = Image(**encode_image_fields(rgb, "rgb8"))
    message.header.frame_id = "bench_camera"
    return message


def _report(configurations: list[Variant], measured: dict[tuple[str, Any], _Measured],
            resident: list[float], running: list[str], *, threads: int, seconds: float,
            rounds: int) -> str:
    reference = configurations[0].label
    lines = [
        "## Node per encoder backend",
        "",
        f"One `state_recognizer` process per backend x precision, all running at once, "
        f"`threads:={threads}`, ViT-B-32 random weights, 1 recognizer, rgb8 frames published "
        f"at {INPUT_RATE_HZ:.0f} Hz to one node at a time, round-robin, {seconds:.0f} s per "
        f"node and size in {rounds} rounds (medians). Ratios are to the torch fp32 node of "
        f"the same run. CPU ms/frame: every thread of the node process per processed frame. "
        f"Running: the backend the node reports in /diagnostics (a fallback shows as torch). "
        f"This machine: {os.cpu_count()} cores, {len(os.sched_getaffinity(0))} usable by "
        f"this process, shared with other work (1-minute load average at the end: "
        f"{os.getloadavg()[0]:.1f}): rates are noisy, CPU per frame much less.",
        "",
        "| node | running | input | frames/s | x torch fp32 | CPU ms/frame | CPU x torch fp32 "
        "| RSS MB |",
        "|---|---|---|---|---|---|---|---|",
    ]
    for index, variant in enumerate(configurations):
        for size in SIZES:
            entry = measured[(variant.label, size)]
            base = measured[(reference, size)]
            fps, cpu = statistics.median(entry.fps), statistics.median(entry.cpu_ms)
            base_fps, base_cpu = statistics.median(base.fps), statistics.median(base.cpu_ms)
            lines.append(
                f"| {variant.label} | {running[index]} | {size[1]}x{size[0]} | {fps:.2f} | "
                f"{fps / base_fps if base_fps else float('nan'):.2f} | {cpu:.1f} | "
                f"{cpu / base_cpu if base_cpu else float('nan'):.2f} | "
                f"{resident[index]:.0f} |")
    return "\n".join(lines) + "\n"
