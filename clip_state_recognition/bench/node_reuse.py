"""Benchmark section ``node_reuse``: what a frame that did not change costs the node.

Three ``state_recognizer`` processes, ViT-B-32 (random weights), one recognizer, the same encoder
defaults (``backend`` and ``precision`` ``auto``) and ``threads``: one with frame reuse at its
defaults (``reuse_threshold`` 0.4, ``reuse_max_age_s`` 10), one with the former maximum age of 2 s,
one with reuse off. Each gets, one node at a time and in turn over the rounds, 640x480 and
1920x1080 rgb8 frames at 30 Hz of two kinds: a *moving* scene (a different rendered room every
message) and a *static* one (one rendered room), both with fresh sensor noise of sigma 4 grey
levels on every message. Measured per node and scene: CPU-seconds per second of stream (every
thread of its process), frames published per second, and the share of frames the node reports
reused (``frames_reused`` in ``/diagnostics``). A fourth process only takes the same frames and
drops them, taken as the node's inference thread takes them (serialized bytes from a wait set,
reliable, history depth 2, the last frame held until the next): its CPU is the floor that transport
and rclpy put under the node at that frame size and rate.
"""

from __future__ import annotations

import time
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.bench.node import INPUT_RATE_HZ, SIZES
from clip_state_recognition.bench.node_runs import (NodeFleet, cpu_seconds, fleet_inputs,
                                                    image_message, measure_in_work_folder,
                                                    publish_paced, start_bare_subscriber,
                                                    stop_nodes, wait_until_subscribed)
from clip_state_recognition.core.encoders.cpu_features import cpu_features
from clip_state_recognition.fixture.families import FAMILIES, render_frame

NOISE_SIGMA = 4.0
VARIANTS = (("reuse on (defaults)", ()), ("reuse on, max age 2 s", ("reuse_max_age_s:=2.0",)),
            ("reuse off", ("reuse_threshold:=0.0",)))
BARE = "bare subscriber"
START_TIMEOUT_S = 900.0
MESSAGES_PER_KIND = 12
"""Distinct messages prepared per scene kind and size (published in a cycle)."""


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


def _counters(bench: NodeFleet, index: int) -> tuple[int, int]:
    """Node ``index``'s latest ``(frames_processed, frames_reused)`` from ``/diagnostics``."""
    values = bench.status_values(index, lambda _, values: "frames_reused" in values)
    return int(values.get("frames_processed", 0)), int(values.get("frames_reused", 0))


def _stream(bench: NodeFleet, index: int, pid: int, messages: list[Any], *, seconds: float
            ) -> tuple[float, float, float]:
    """(CPU-seconds per second, published states per second, reused share) of one stream."""
    time.sleep(2.5)  # a /diagnostics period, so the counters read before are current
    processed_before, reused_before = _counters(bench, index)
    with bench.lock:
        published_before = len(bench.states[index])
    cpu_before = cpu_seconds(pid)
    elapsed = publish_paced([bench.publishers[index]], messages, rate_hz=INPUT_RATE_HZ,
                            seconds=seconds)
    cpu = cpu_seconds(pid) - cpu_before
    time.sleep(2.5)
    processed_after, reused_after = _counters(bench, index)
    with bench.lock:
        published = len(bench.states[index]) - published_before
    processed = max(processed_after - processed_before, 1)
    return cpu / elapsed, published / elapsed, (reused_after - reused_before) / processed


def run(*, quick: bool) -> str:
    """Measure and return the Markdown section."""
    return measure_in_work_folder(partial(_run, quick=quick), prefix="bench_node_reuse_")


def _run(work: Path, *, quick: bool) -> str:
    seconds = 6.0 if quick else 12.0
    rounds = 1 if quick else 2
    threads, spec, cache, recognizer = fleet_inputs(work)
    bench = NodeFleet("bench_reuse_publisher", "reuse", len(VARIANTS) + 1)
    processes = [bench.start_node(index, spec, recognizer, threads=threads, cache=cache,
                                  parameters=("reuse_threshold:=0.4", *extra),
                                  log=work / f"node_{index}.log")
                 for index, (_, extra) in enumerate(VARIANTS)]
    processes.append(start_bare_subscriber(bench.image_topic(len(VARIANTS)),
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
