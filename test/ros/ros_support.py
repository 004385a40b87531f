"""Helpers of the ROS tests: frames, recognizer files for the tiny model, expected states."""

from __future__ import annotations

import dataclasses
import json
import signal
import subprocess
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any

import pytest

import numpy as np
from builtin_interfaces.msg import Time
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import CompressedImage, Image

from clip_state_recognition.bags.image_encode import encode_compressed_fields, encode_image_fields
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.recognizer_file import (
    ModelRef,
    Provenance,
    Recognizer,
    dump_recognizer,
    load_recognizers,
    save_recognizer,
)

FRAME_ID = "head_camera_rgb_optical_frame"
LATCHED = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                     reliability=ReliabilityPolicy.RELIABLE,
                     durability=DurabilityPolicy.TRANSIENT_LOCAL)
RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=50,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
TINY_REF = ModelSpec.tiny_random().model_ref()


def frame(seed: int, height: int = 48, width: int = 64) -> np.ndarray:
    """A test frame: smooth colour blobs, different for every seed."""
    rng = np.random.default_rng(seed)
    coarse = rng.integers(0, 256, (4, 4, 3)).astype(np.float32)
    rows = np.linspace(0, 3, height)[:, None]
    cols = np.linspace(0, 3, width)[None, :]
    image = np.zeros((height, width, 3), np.float32)
    for channel in range(3):
        image[..., channel] = coarse[rows.astype(int), cols.astype(int), channel]
    return image.astype(np.uint8)


def stamp(seconds: int, nanoseconds: int = 0) -> Time:
    return Time(sec=seconds, nanosec=nanoseconds)


def image_message(rgb: np.ndarray, *, seconds: int, encoding: str = "rgb8",
                  row_padding: int = 0) -> Image:
    message = Image(**encode_image_fields(rgb, encoding, row_padding=row_padding))
    message.header.stamp = stamp(seconds)
    message.header.frame_id = FRAME_ID
    return message


def compressed_message(rgb: np.ndarray, *, seconds: int, image_format: str = "png"
                       ) -> CompressedImage:
    message = CompressedImage(**encode_compressed_fields(rgb, image_format))
    message.header.stamp = stamp(seconds)
    message.header.frame_id = FRAME_ID
    return message


def tiny_recognizer(name: str, texts: list[str], weights: list[float], threshold: float, *,
                    model: ModelRef = TINY_REF) -> Recognizer:
    polarity = [1 if weight >= 0 else -1 for weight in weights]
    return Recognizer.from_arrays(
        name=name, texts=texts, polarity=polarity, weights=weights, threshold=threshold,
        model=model, provenance=Provenance(method="OPT-2", fitted=True))


@dataclass
class Scene:
    """Recognizers for the tiny model with thresholds placed around two frames' scores."""

    frames: dict[str, np.ndarray]
    recognizers: dict[str, Recognizer]
    scores: dict[str, dict[str, float]]

    def expected(self, frame_name: str) -> dict[str, tuple[bool, float]]:
        """``name -> (state, margin)`` the node must publish for a frame."""
        return {name: (self.scores[frame_name][name] > recognizer.threshold,
                       self.scores[frame_name][name] - recognizer.threshold)
                for name, recognizer in self.recognizers.items()}

    def write(self, folder: Path, names: list[str] | None = None) -> Path:
        folder.mkdir(parents=True, exist_ok=True)
        for name in names or list(self.recognizers):
            save_recognizer(self.recognizers[name], folder / f"{name}.yaml")
        return folder


def build_scene() -> Scene:
    """Embed two frames with the tiny model (as the node will) and place the thresholds."""
    import torch

    from clip_state_recognition.core.bank import RecognizerBank
    from clip_state_recognition.core.embedding import ClipEmbedder

    torch.set_num_threads(1)
    embedder = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    frames = {"a": frame(1), "b": frame(2)}
    prompts = {
        "door_open": (["an open door", "a closed door"], [1.0, -1.0]),
        "light_on": (["a bright room", "a dark room"], [0.8, -0.6]),
        "water_running": (["running water", "a dry sink", "a tap"], [1.0, -0.5, 0.25]),
    }
    drafts = {name: tiny_recognizer(name, texts, weights, 0.0)
              for name, (texts, weights) in prompts.items()}
    bank = RecognizerBank.build(list(drafts.values()), embedder)
    embeddings = np.stack([embedder.embed_image(image) for image in frames.values()])
    scores = {key: dict(zip(bank.names, row.tolist()))
              for key, row in zip(frames, bank.evaluate_batch(embeddings))}
    a_door, b_door = scores["a"]["door_open"], scores["b"]["door_open"]
    if abs(a_door - b_door) < 1e-4:
        raise AssertionError("the two test frames score alike; pick other seeds")
    thresholds = {
        "door_open": (a_door + b_door) / 2,
        "light_on": min(scores["a"]["light_on"], scores["b"]["light_on"]) - 0.05,
        "water_running": max(scores["a"]["water_running"],
                             scores["b"]["water_running"]) + 0.05,
    }
    recognizers = {name: tiny_recognizer(name, *prompts[name], thresholds[name])
                   for name in prompts}
    return Scene(frames=frames, recognizers=recognizers, scores=scores)


def with_threshold(recognizer: Recognizer, threshold: float) -> str:
    """The YAML of ``recognizer`` with another threshold."""
    return dump_recognizer(dataclasses.replace(recognizer, threshold=threshold))


def values_of(status: Any) -> dict[str, str]:
    return {pair.key: pair.value for pair in status.values}


def answer_states(message: str) -> dict[str, Any]:
    return json.loads(message)


@dataclass(frozen=True)
class RosInstall:
    """A colcon install of this package."""

    prefix: Path
    site_packages: Path
    lib: Path
    share: Path

    def executable(self, name: str) -> Path:
        """An installed console script, as ``ros2 run`` would find it."""
        return self.lib / name


@dataclass
class NodeProcess:
    """A node started from the install, its output going to files."""

    process: subprocess.Popen
    stdout_path: Path
    stderr_path: Path
    stopped_with: int | None = field(default=None)

    def output(self) -> str:
        """Everything the process wrote so far (stdout then stderr)."""
        return self.stdout_path.read_text(errors="replace") + \
            self.stderr_path.read_text(errors="replace")

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, sig: int = signal.SIGINT, *, timeout: float = 20.0) -> int:
        """Send ``sig`` and wait; returns the exit status."""
        if self.alive():
            self.process.send_signal(sig)
            self.stopped_with = sig
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            pytest.fail(f"node did not stop within {timeout} s of signal {sig}:\n"
                        f"{self.output()[-3000:]}")

    def wait_exit(self, timeout: float) -> int:
        """Wait for the process to exit on its own; returns the exit status."""
        try:
            return self.process.wait(timeout=timeout)
        except subprocess.TimeoutExpired:
            self.process.kill()
            self.process.wait()
            pytest.fail(f"node still running after {timeout} s:\n{self.output()[-3000:]}")


def launch_node(install: RosInstall, env: dict[str, str], folder: Path,
                ros_arguments: list[str], *, executable: str = "state_recognizer",
                label: str = "node") -> NodeProcess:
    """Start an installed executable with ``--ros-args`` and the given arguments."""
    stdout_path = folder / f"{label}.stdout"
    stderr_path = folder / f"{label}.stderr"
    with open(stdout_path, "wb") as stdout, open(stderr_path, "wb") as stderr:
        process = subprocess.Popen(
            [str(install.executable(executable)), "--ros-args", *ros_arguments],
            env=env, cwd=folder, stdout=stdout, stderr=stderr)
    return NodeProcess(process, stdout_path, stderr_path)


def evaluate_demo_bag(**options: Any) -> Any:
    """The demo bag decided offline by torch fp32 on the fixture model with
    ``DEFAULT_RECOGNIZERS``, per header stamp (``evaluate_bag``; ``options``: e.g.
    ``stability``). The reference the nodes' published decisions are compared with."""
    import os

    import torch

    from clip_state_recognition.demo.config import IMAGE_TOPIC
    from clip_state_recognition.demo.files import DEFAULT_BAG, DEFAULT_LABELS, DEFAULT_RECOGNIZERS
    from clip_state_recognition.bags.labels import load_labels
    from clip_state_recognition.core.bank import RecognizerBank
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.usecases.bag_evaluation import evaluate_bag

    torch.set_num_threads(int(os.environ.get("OMP_NUM_THREADS", "1")))
    embedder = ClipEmbedder(ModelSpec.fixture(), device="cpu")
    recognizers, errors = load_recognizers([DEFAULT_RECOGNIZERS],
                                           expected_model=embedder.model_ref)
    assert not errors, errors
    bank = RecognizerBank.build(recognizers, embedder)
    return evaluate_bag(DEFAULT_BAG, load_labels(DEFAULT_LABELS), bank, embedder,
                        topic=IMAGE_TOPIC, **options)
