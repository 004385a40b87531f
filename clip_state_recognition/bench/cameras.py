"""Benchmark section ``cameras``: N cameras in one node (``image_topics``) against N nodes."""

from __future__ import annotations

import os
import subprocess
import sys
import threading
import time
from dataclasses import dataclass
from functools import partial
from pathlib import Path
from typing import Any

from clip_state_recognition.bench.embedding import photo_like_frame
from clip_state_recognition.bench.node_runs import (cpu_seconds, image_message,
                                                    measure_in_work_folder, model_arguments,
                                                    publish_paced, resident_mb,
                                                    start_recognizer_node, stop_nodes,
                                                    write_recognizers)
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.ros.spinning_node import SpinningNode

CAMERA_RATE_HZ = 10.0
CAMERA_COUNTS = (1, 2, 4)
SIZE = (480, 640)


@dataclass(frozen=True)
class SetupResult:
    """What one set-up did while every camera streamed."""

    label: str
    cameras: int
    per_camera_fps: tuple[float, ...]
    cpu_ms_per_frame: float
    resident_mb: float


class _Publishers(SpinningNode):
    """This process's rclpy side: one image publisher per camera, every node's ``~/states``."""

    def __init__(self, cameras: int) -> None:
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        super().__init__("bench_cameras")
        self.reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.topics = [f"/bench/cam{index}/image_raw" for index in range(cameras)]
        self.publishers = [self.node.create_publisher(Image, topic, self.reliable)
                           for topic in self.topics]
        self.lock = threading.Lock()
        self.counts: dict[str, int] = {}

    def watch_states(self, node_name: str, *, camera: str | None) -> None:
        """Count ``/<node_name>/states`` messages per camera (``camera``: a one-camera node)."""
        from diagnostic_msgs.msg import DiagnosticArray

        def count(message: Any) -> None:
            values = message.status[0].values if message.status else []
            name = camera or next((pair.value for pair in values if pair.key == "camera"), "?")
            with self.lock:
                self.counts[name] = self.counts.get(name, 0) + 1

        self.node.create_subscription(DiagnosticArray, f"/{node_name}/states", count,
                                      self.reliable)

    def snapshot(self) -> dict[str, int]:
        with self.lock:
            return dict(self.counts)

    def subscribed(self) -> bool:
        return all(publisher.get_subscription_count() > 0 for publisher in self.publishers)


def _start(arguments: list[str], log: Path) -> subprocess.Popen[bytes]:
    return start_recognizer_node(
        arguments, log, environment={"OMP_NUM_THREADS": os.environ.get("OMP_NUM_THREADS", "1")})


def _measure(*, cameras: int, one_node: bool, spec: ModelSpec, recognizers: list[Path],
             work: Path, seconds: float) -> SetupResult:
    side = _Publishers(cameras)
    processes: list[subprocess.Popen[bytes]] = []
    names = [f"cam{index}" for index in range(cameras)]
    try:
        common = model_arguments(spec, recognizers)
        if one_node:
            entries = ",".join(f"'{name}:{topic}'" for name, topic in zip(names, side.topics))
            processes.append(_start([*common, "-r", "__node:=bench_multi",
                                     "-p", f"image_topics:=[{entries}]"],
                                    work / f"multi_{cameras}.log"))
            side.watch_states("bench_multi", camera=None)
        else:
            for name, topic in zip(names, side.topics):
                processes.append(_start([*common, "-r", f"__node:=bench_{name}",
                                         "-p", f"image_topic:={topic}",
                                         "-p", f"state_prefix:=/bench_state/{name}"],
                                        work / f"single_{cameras}_{name}.log"))
                side.watch_states(f"bench_{name}", camera=name)
        deadline = time.monotonic() + 600
        while not side.subscribed():
            if time.monotonic() > deadline or any(p.poll() is not None for p in processes):
                raise RuntimeError(f"the nodes did not subscribe; see the logs in {work}")
            time.sleep(0.1)
        stream = partial(publish_paced, side.publishers, [image_message(photo_like_frame(*SIZE))],
                         rate_hz=CAMERA_RATE_HZ)
        stream(seconds=4.0)
        time.sleep(1.0)
        before, cpu_before = side.snapshot(), sum(cpu_seconds(p.pid) for p in processes)
        stream(seconds=seconds)
        time.sleep(1.0)
        after, cpu_after = side.snapshot(), sum(cpu_seconds(p.pid) for p in processes)
        resident = sum(resident_mb(p.pid) for p in processes)
    finally:
        stop_nodes(processes)
        side.close()
    processed = [after.get(name, 0) - before.get(name, 0) for name in names]
    total = sum(processed)
    return SetupResult(
        label="1 node" if one_node else f"{cameras} node(s)", cameras=cameras,
        per_camera_fps=tuple(count / seconds for count in processed),
        cpu_ms_per_frame=1e3 * (cpu_after - cpu_before) / total if total else float("nan"),
        resident_mb=resident)


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    return measure_in_work_folder(partial(_run, quick=quick), prefix="bench_cameras_")


def _run(work: Path, *, quick: bool) -> str:
    seconds = 8.0 if quick else 20.0
    models = [("ViT-B-32 (random weights)", ModelSpec(name="ViT-B-32", pretrained=None))]
    if not quick:
        models.append(("fixture-sized tiny model", ModelSpec.tiny_random()))
    threads = os.environ.get("OMP_NUM_THREADS", "1")
    lines = [
        "## Cameras",
        "",
        f"N cameras at {SIZE[1]}x{SIZE[0]} rgb8, {CAMERA_RATE_HZ:.0f} Hz each, published by this "
        "process over Fast DDS (shared memory): one node with `image_topics` (the newest frame of "
        "each waiting camera embedded in one forward pass) against N single-camera nodes; "
        f"{threads} torch thread(s) per node process, {seconds:.0f} s per set-up after a 4 s "
        "warm-up, the set-ups one after the other. CPU ms/frame: CPU time of all node processes "
        "(every thread) per processed frame; RSS: all node processes together. The machine has "
        f"{os.cpu_count()} cores (1-minute load average at the start: {os.getloadavg()[0]:.1f}); "
        "frames/s move with other load on it, CPU per frame much less.",
        "",
    ]
    for model_label, spec in models:
        recognizers = write_recognizers(work / spec.name.replace("/", "_"), spec, 3)
        results: list[SetupResult] = []
        for cameras, one_node in [(count, one) for count in CAMERA_COUNTS
                                  for one in (True, False) if count > 1 or one]:
            print(f"bench cameras: {model_label}, {cameras} camera(s), "
                  f"{'one node' if one_node else 'one node each'}", file=sys.stderr, flush=True)
            results.append(_measure(cameras=cameras, one_node=one_node, spec=spec,
                                    recognizers=recognizers, work=work, seconds=seconds))
        lines += [f"{model_label}, 3 recognizers:", "",
                  "| cameras | set-up | frames/s per camera | total frames/s | "
                  "CPU ms/frame | RSS MB |",
                  "|---|---|---|---|---|---|"]
        lines += [f"| {result.cameras} | {result.label} | "
                  + " / ".join(f"{fps:.2f}" for fps in result.per_camera_fps)
                  + f" | {sum(result.per_camera_fps):.2f} | {result.cpu_ms_per_frame:.1f} | "
                  f"{result.resident_mb:.0f} |" for result in results]
        lines.append("")
        for cameras in CAMERA_COUNTS[1:]:
            pair = [result for result in results if result.cameras == cameras]
            if len(pair) == 2:
                one, many = pair
                lines.append(
                    f"- {cameras} cameras: one node costs {one.cpu_ms_per_frame:.1f} CPU "
                    f"ms/frame against {many.cpu_ms_per_frame:.1f} for {cameras} nodes "
                    f"({100 * (one.cpu_ms_per_frame / many.cpu_ms_per_frame - 1):+.0f} %), "
                    f"{one.resident_mb:.0f} MB against {many.resident_mb:.0f} MB.")
        lines.append("")
    return "\n".join(lines) + "\n"
