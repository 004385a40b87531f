"""What the node benchmarks share: the nodes they start and this process's rclpy side.

Nodes run from this source tree on a DDS domain of their own, limited to this host, with
``config/fastdds_large_shm.xml``. Importing this module loads no ROS.
"""

from __future__ import annotations

import dataclasses
import os
import subprocess
import sys
import tempfile
import threading
import time
from collections.abc import Callable, Mapping, Sequence
from functools import partial
from pathlib import Path
from typing import Any

import numpy as np

from clip_state_recognition.bags.image_encode import encode_image_fields
from clip_state_recognition.core.encoders import default_threads
from clip_state_recognition.core.model_spec import ModelSpec
from clip_state_recognition.core.recognizer_file import load_recognizers, save_recognizer

REPO = Path(__file__).resolve().parents[2]
SHIPPED = REPO / "recognizers" / "vit_b32"
DDS_PROFILE = REPO / "config" / "fastdds_large_shm.xml"
STOP_TIMEOUT_S = 30.0
"""How long a node may take to exit after SIGTERM before it is killed."""


def measure_in_work_folder(measure: Callable[[Path], str], *, prefix: str) -> str:
    """``measure(folder)`` for a temporary folder, on a DDS domain of this host unless set."""
    os.environ.setdefault("ROS_DOMAIN_ID", str(1 + os.getpid() % 101))
    os.environ.setdefault("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    for variable in ("FASTRTPS_DEFAULT_PROFILES_FILE", "FASTDDS_DEFAULT_PROFILES_FILE"):
        os.environ.setdefault(variable, str(DDS_PROFILE))
    with tempfile.TemporaryDirectory(prefix=prefix) as folder:
        return measure(Path(folder))


def write_recognizers(folder: Path, spec: ModelSpec, count: int) -> list[Path]:
    """``count`` recognizers for ``spec`` made from the shipped prompt sets (renamed)."""
    shipped, errors = load_recognizers([SHIPPED])
    if errors or not shipped:
        raise RuntimeError(f"cannot read the shipped recognizers in {SHIPPED}: {errors}; "
                           "restore that folder from the repository")
    folder.mkdir(parents=True, exist_ok=True)
    paths = []
    for index in range(count):
        base = shipped[index % len(shipped)]
        recognizer = dataclasses.replace(base, name=f"{base.name}_{index}", model=spec.model_ref())
        path = folder / f"{recognizer.name}.yaml"
        save_recognizer(recognizer, path)
        paths.append(path)
    return paths


def fleet_inputs(work: Path) -> tuple[int, ModelSpec, Path, Path]:
    """``(threads, spec, cache, recognizer)`` for a fleet of ViT-B-32 (random weights) nodes."""
    threads = int(os.environ.get("CLIP_STATE_BENCH_THREADS", "0") or 0) or default_threads()
    spec = ModelSpec(name="ViT-B-32", pretrained=None)
    cache = Path(os.environ.get("CLIP_STATE_CACHE_DIR") or work / "cache")
    return threads, spec, cache, write_recognizers(work / "one", spec, 1)[0]


def model_arguments(spec: ModelSpec, recognizers: Sequence[Path]) -> list[str]:
    """ROS arguments for a node on ``spec`` with ``recognizers``, reliable QoS, reuse off."""
    arguments = ["-p", "image_reliability:=reliable", "-p", "reuse_threshold:=0.0",
                 "-p", "recognizers:=[" + ",".join(f"'{p}'" for p in recognizers) + "]",
                 "-p", f"model_name:={spec.name}",
                 "-p", f"model_pretrained:={spec.pretrained or 'none'}"]
    if spec.config is not None:
        arguments += ["-p", f"model_config:={spec.config}"]
    return arguments


def _start_logged(command: list[str], log: Path,
                  environment: Mapping[str, str] | None = None) -> subprocess.Popen[bytes]:
    """Start ``command`` with this checkout first on ``PYTHONPATH``, its output to ``log``."""
    env = {**os.environ, **(environment or {})}
    env["PYTHONPATH"] = os.pathsep.join([str(REPO)] + [p for p in [env.get("PYTHONPATH")] if p])
    with open(log, "wb") as output:
        return subprocess.Popen(command, env=env, stdout=output, stderr=subprocess.STDOUT)


def start_recognizer_node(arguments: Sequence[str], log: Path, *,
                          environment: Mapping[str, str] | None = None
                          ) -> subprocess.Popen[bytes]:
    """Start ``state_recognizer`` with ROS ``arguments`` (what follows ``--ros-args``)."""
    return _start_logged([sys.executable, "-m", "clip_state_recognition.ros.node_main",
                          "--ros-args", *arguments], log, environment)


def start_bare_subscriber(topic: str, log: Path) -> subprocess.Popen[bytes]:
    """A process that takes ``topic``'s images as the node does and drops them."""
    code = ("from clip_state_recognition.bench.node_runs import take_and_drop; "
            f"take_and_drop({topic!r})")
    return _start_logged([sys.executable, "-c", code], log)


def publish_paced(publishers: Sequence[Any], messages: Sequence[Any], *, rate_hz: float,
                  seconds: float) -> float:
    """Publish ``messages`` in a cycle at ``rate_hz`` for ``seconds``; the seconds it took."""
    period = 1.0 / rate_hz
    begin = time.perf_counter()
    count = 0
    while time.perf_counter() - begin < seconds:
        message = messages[count % len(messages)]
        message.header.stamp.sec, message.header.stamp.nanosec = divmod(time.time_ns(), 10**9)
        for publisher in publishers:
            publisher.publish(message)
        count += 1
        time.sleep(max(0.0, begin + count * period - time.perf_counter()))
    return time.perf_counter() - begin


class NodeFleet:
    """This process's side of ``count`` nodes ``<prefix>_node_<i>``: image publishers, the
    arrival times of their ``~/states`` (:attr:`states`) and every ``/diagnostics`` array."""

    def __init__(self, name: str, prefix: str, count: int) -> None:
        from diagnostic_msgs.msg import DiagnosticArray
        from rclpy.qos import QoSProfile, ReliabilityPolicy
        from sensor_msgs.msg import Image

        from clip_state_recognition.ros.spinning_node import SpinningNode

        self._spinning = SpinningNode(name)
        self.node = self._spinning.node
        self.prefix = prefix
        reliable = QoSProfile(depth=10, reliability=ReliabilityPolicy.RELIABLE)
        self.lock = threading.Lock()
        self.publishers = [self.node.create_publisher(Image, self.image_topic(index), reliable)
                           for index in range(count)]
        self.states: list[list[float]] = [[] for _ in range(count)]
        self.diagnostics: list[Any] = []
        for index in range(count):
            self.node.create_subscription(DiagnosticArray, f"/{prefix}_node_{index}/states",
                                          partial(self._on_states, index), reliable)
        self.node.create_subscription(DiagnosticArray, "/diagnostics",
                                      self.diagnostics.append, reliable)

    def _on_states(self, index: int, message: Any) -> None:
        with self.lock:
            self.states[index].append(time.perf_counter())

    def image_topic(self, index: int) -> str:
        """The image topic of node ``index``."""
        return f"/{self.prefix}_{index}/image_raw"

    def start_node(self, index: int, spec: ModelSpec, recognizer: Path, *, threads: int,
                   cache: Path, parameters: Sequence[str], log: Path
                   ) -> subprocess.Popen[bytes]:
        """Start node ``index`` on CPU with the extra ``name:=value`` ``parameters``."""
        arguments = [*model_arguments(spec, [recognizer]), "-r",
                     f"__node:={self.prefix}_node_{index}",
                     "-p", f"image_topic:={self.image_topic(index)}", "-p", f"threads:={threads}",
                     "-p", f"encoder_cache_dir:={cache}", "-p", "device:=cpu",
                     *(item for parameter in parameters for item in ("-p", parameter))]
        return start_recognizer_node(arguments, log)

    def status_values(self, index: int, wanted: Callable[[str, Mapping[str, str]], bool]
                      ) -> dict[str, str]:
        """Node ``index``'s latest ``/diagnostics`` values that ``wanted`` accepts, or ``{}``."""
        for array in reversed(list(self.diagnostics)):
            for status in array.status:
                if status.name.startswith(f"{self.prefix}_node_{index}:"):
                    values = {pair.key: pair.value for pair in status.values}
                    if wanted(status.name, values):
                        return values
        return {}

    def stream(self, index: int, pid: int, message: Any, *, rate_hz: float, seconds: float
               ) -> tuple[float, float]:
        """Stream ``message`` to node ``index``; its processed frames/s and CPU ms per frame."""
        with self.lock:
            first = len(self.states[index])
        cpu_before = cpu_seconds(pid)
        publish_paced([self.publishers[index]], [message], rate_hz=rate_hz, seconds=seconds)
        time.sleep(1.0)
        cpu = cpu_seconds(pid) - cpu_before
        with self.lock:
            window = self.states[index][first:]
        fps = (len(window) - 1) / (window[-1] - window[0]) if len(window) >= 2 else 0.0
        return fps, (1e3 * cpu / len(window) if window else float("nan"))

    def close(self) -> None:
        """Destroy the node and shut its context down."""
        self._spinning.close()


def take_and_drop(topic: str) -> None:
    """Take ``topic``'s images as the node's inference thread does, until terminated; like the
    node, it holds the last frame until the next (freeing it first adds a cost it never pays)."""
    import rclpy
    from rclpy.qos import ReliabilityPolicy
    from sensor_msgs.msg import Image

    from clip_state_recognition.ros.frame_source import PulledSubscription, image_qos

    rclpy.init()
    node = rclpy.create_node("bench_bare_subscriber")
    subscription = PulledSubscription(node, Image, topic, image_qos(ReliabilityPolicy.RELIABLE),
                                      serialized=True)
    taken = None
    while rclpy.ok():  # rclpy shuts the context down on SIGTERM
        taken = subscription.take(1.0) or taken


def wait_until_subscribed(publishers: Sequence[Any], processes: Sequence[subprocess.Popen[bytes]],
                          labels: Sequence[str], logs: Sequence[Path], *, timeout_s: float
                          ) -> None:
    """Wait until each node ``i`` subscribes to ``publishers[i]`` (else ``RuntimeError``)."""
    deadline = time.monotonic() + timeout_s
    for publisher, process, label, log in zip(publishers, processes, labels, logs):
        while publisher.get_subscription_count() < 1:
            if process.poll() is not None or time.monotonic() > deadline:
                raise RuntimeError(f"node {label} did not come up:\n"
                                   f"{log.read_text(errors='replace')[-2000:]}")
            time.sleep(0.2)


def stop_nodes(processes: Sequence[subprocess.Popen[bytes]]) -> list[int]:
    """SIGTERM every process at once, then wait for each (killed after 30 s); exit codes."""
    for process in processes:
        process.terminate()
    codes = []
    for process in processes:
        try:
            codes.append(process.wait(timeout=STOP_TIMEOUT_S))
        except subprocess.TimeoutExpired:
            process.kill()
            codes.append(process.wait())
    return codes


def cpu_seconds(pid: int) -> float:
    """User + system CPU time of every thread of process ``pid``."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


def resident_mb(pid: int) -> float:
    """Resident memory of process ``pid`` in MB (NaN when ``/proc`` does not say)."""
    for line in Path(f"/proc/{pid}/status").read_text().splitlines():
        if line.startswith("VmRSS:"):
            return int(line.split()[1]) / 1024
    return float("nan")


def image_message(rgb: np.ndarray) -> Any:
    """A ``sensor_msgs/Image`` (rgb8, frame ``bench_camera``) holding ``rgb``."""
    from sensor_msgs.msg import Image

    message = Image(**encode_image_fields(rgb, "rgb8"))
    message.header.frame_id = "bench_camera"
    return message
