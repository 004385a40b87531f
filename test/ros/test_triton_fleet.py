"""A fleet on one encoder: installed nodes with ``backend:=triton`` against a real PyTriton server.

Real processes only: ``clip-state serve`` (from ``.venv-triton``, see
``test/serving/triton_support.py``), node processes from the colcon install and replays of the
demo bag over DDS. Asserts what a lab would see: two robots on two topics publish the
decisions a local torch encoder computes for the same frames; a node started before its
server warns and retries, then recognises once the server is up; a server killed mid-run stops
the states and turns ``/diagnostics`` to ERROR within ``stale_input_s``, and recognition
resumes by itself when the server is back, with the same node processes.
"""

from __future__ import annotations

import subprocess
import sys
import time
from pathlib import Path
from typing import Any

import pytest

pytest.importorskip("rclpy")
sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "serving"))

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from clip_state_recognition.demo.config import IMAGE_TOPIC
from clip_state_recognition.demo.files import DEFAULT_BAG, DEFAULT_RECOGNIZERS
from clip_state_recognition.ros.states_monitor import parse_states_message
from ros_support import RELIABLE
from triton_support import ServerProcess, free_ports, triton_python

pytestmark = pytest.mark.triton
RECOGNIZERS = DEFAULT_RECOGNIZERS
MARGIN_TOLERANCE = 1e-4
"""Server and local fp32 embeddings differ by float rounding only."""
MIN_FRAMES = 30
STALE_INPUT_S = 2.0
ERROR_SLACK_S = 3.0
"""Beyond ``stale_input_s``: the 1 s diagnostics period and the request timeout."""
RESUME_TIMEOUT_S = 90.0
"""Server start (about 10 s alone, more on a busy machine) plus the longest retry backoff."""


def _robot(start_node, name: str, url: str, **extra: str):
    arguments = ["-r", f"__node:={name}", "-p", "backend:=triton", "-p", f"triton_url:={url}",
                 "-p", f"image_topic:=/{name}/camera/compressed", "-p", "compressed:=true",
                 "-p", "image_reliability:=reliable", "-p", f"recognizers:=['{RECOGNIZERS}']",
                 "-p", f"state_prefix:=/{name}/state", "-p", f"stale_input_s:={STALE_INPUT_S}"]
    for key, value in extra.items():
        arguments += ["-p", f"{key}:={value}"]
    return start_node(arguments)


def _replay(ros_env: dict[str, str], name: str, *, rate: float, loop: bool = False
            ) -> subprocess.Popen[bytes]:
    command = [sys.executable, "-m", "clip_state_recognition.ros.replay_node",
               str(DEFAULT_BAG), "--topic", IMAGE_TOPIC, "--rate", f"{rate:g}",
               "--qos-reliability", "reliable", "--wait-for-subscribers", "1",
               "--wait-timeout", "60", "--quiet", *(["--loop"] if loop else []),
               "--ros-args", "-r", f"{IMAGE_TOPIC}:=/{name}/camera/compressed"]
    return subprocess.Popen(command, env=ros_env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.DEVNULL)


def _wait_for_output(node: Any, text: str, timeout: float) -> None:
    deadline = time.monotonic() + timeout
    while text not in node.output():
        assert node.alive(), node.output()[-3000:]
        assert time.monotonic() < deadline, f"no '{text}' in:\n{node.output()[-3000:]}"
        time.sleep(0.2)


def _model_statuses(diagnostics: list[Any], name: str) -> list[DiagnosticStatus]:
    return [status for array in list(diagnostics) for status in array.status
            if status.name == f"{name}: model"]


def _server(tmp_path: Path, ports: list[int] | None = None) -> ServerProcess:
    return ServerProcess(tmp_path / "server.log", ports=ports)


def test_two_robots_share_one_server_and_publish_the_local_decisions(
        start_node, ros_helper, ros_env, torch_offline, tmp_path: Path):
    triton_python()
    server = _server(tmp_path).start()
    try:
        names = ("robot_a", "robot_b")
        received = {name: ros_helper.collect(DiagnosticArray, f"/{name}/states", RELIABLE)
                    for name in names}
        nodes = {name: _robot(start_node, name, server.url) for name in names}
        for node in nodes.values():
            _wait_for_output(node, f"at {server.url} (backend triton", 90)
        replays = [_replay(ros_env, name, rate=2.0) for name in names]
        for replay in replays:
            assert replay.wait(timeout=300) == 0
        time.sleep(2.0)
    finally:
        server.stop()
    by_stamp = {frame.stamp_ns: frame for frame in torch_offline.frames}
    for name in names:
        frames = [parse_states_message(message) for message in received[name]]
        assert len(frames) >= MIN_FRAMES, f"{name}: {len(frames)} frames\n" \
            f"{nodes[name].output()[-3000:]}"
        compared = 0
        for published in frames:
            expected = by_stamp[published.stamp_ns]
            for index, recognizer in enumerate(torch_offline.names):
                margin = expected.scores[index] - torch_offline.thresholds[index]
                assert published.scores[recognizer] == pytest.approx(
                    expected.scores[index], abs=MARGIN_TOLERANCE)
                if abs(margin) > MARGIN_TOLERANCE:
                    assert published.raw_states[recognizer] == expected.raw_states[index], (
                        f"{name}: {recognizer} at stamp {published.stamp_ns}")
                    compared += 1
        assert compared >= MIN_FRAMES * len(torch_offline.names)


def test_server_down_at_start_then_killed_mid_run_and_restarted(
        start_node, ros_helper, ros_env, tmp_path: Path):
    triton_python()
    ports = free_ports(3)
    server = _server(tmp_path, ports)
    name = "robot_c"
    states = ros_helper.collect(DiagnosticArray, f"/{name}/states", RELIABLE)
    diagnostics = ros_helper.collect(DiagnosticArray, "/diagnostics")
    node = _robot(start_node, name, server.url, triton_timeout_s="1.0")
    replay = _replay(ros_env, name, rate=1.0, loop=True)
    try:
        ros_helper.wait_for(lambda: any(
            status.level == DiagnosticStatus.WARN and "not connected yet, retrying"
            in status.message for status in _model_statuses(diagnostics, name)), 60,
            what="a warning that the server is not connected yet")
        time.sleep(3.0)
        assert node.alive() and not states, "no states without an encoder, and no crash"
        server.start()
        ros_helper.wait_for(lambda: len(states) >= 5, RESUME_TIMEOUT_S,
                            what="states once the server is up")
        server.kill()
        killed_at = time.monotonic()
        ros_helper.wait_for(lambda: any(
            status.level == DiagnosticStatus.ERROR
            for status in _model_statuses(diagnostics, name)[-3:]),
            STALE_INPUT_S + ERROR_SLACK_S + 5, what="/diagnostics ERROR after the kill")
        assert time.monotonic() - killed_at <= STALE_INPUT_S + ERROR_SLACK_S + 5
        error = [status for status in _model_statuses(diagnostics, name)
                 if status.level == DiagnosticStatus.ERROR][-1]
        assert "lost: no frame recognised for" in error.message
        count = len(states)
        time.sleep(2.0)
        assert len(states) - count <= 1, "states kept coming with the server down"
        server.start()
        ros_helper.wait_for(lambda: len(states) >= count + 5, RESUME_TIMEOUT_S,
                            what="states again after the restart")
        ros_helper.wait_for(lambda: [status.level for status in _model_statuses(
            diagnostics, name)][-1:] == [DiagnosticStatus.OK], 10,
            what="/diagnostics OK again")
        assert node.alive(), "the node was restarted"
        assert "Traceback" not in node.output(), node.output()[-3000:]
    finally:
        replay.terminate()
        replay.wait(timeout=20)
        server.stop()
