"""The encoder server as an image embedder: unavailable while down, back by itself, no Triton.

The node's behaviour against a real server is ``test_triton_fleet.py`` (``make test-triton``);
here a stand-in client shows the retry contract, and a node whose server is down shows the
warning and that it keeps running.
"""

from __future__ import annotations

import time
from typing import Any

import numpy as np
import pytest

pytest.importorskip("rclpy")

from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus

from clip_state_recognition.demo.files import DEFAULT_RECOGNIZERS
from clip_state_recognition.errors import EncoderUnavailableError
from clip_state_recognition.ros import remote_encoder
from clip_state_recognition.ros.fault_reports import FaultReporter
from clip_state_recognition.usecases.encoder_setup import EncoderOptions

URL = "http://127.0.0.1:9"


class Logger:
    def __init__(self) -> None:
        self.lines: list[str] = []

    def warning(self, text: str) -> None:
        self.lines.append(text)

    error = warning


class FlakyClient:
    """Answers with unit rows unless ``down``; counts the frames it was sent."""

    def __init__(self) -> None:
        self.down = False
        self.sent = 0

    def embed_images(self, images: list[np.ndarray]) -> np.ndarray:
        if self.down:
            raise EncoderUnavailableError("connection refused", url=URL)
        self.sent += len(images)
        return np.tile([1.0, 0.0], (len(images), 1))


def test_a_server_is_an_embedder_unavailable_while_down_and_back_by_itself(monkeypatch):
    client = FlakyClient()
    monkeypatch.setattr(remote_encoder, "connect_remote", lambda options: client)
    installed: list[Any] = []
    logger = Logger()
    encoder = remote_encoder.RemoteEncoder(
        EncoderOptions(backend="triton", triton_url=URL), install=installed.append,
        logger=logger, faults=FaultReporter(logger))
    encoder.connect()
    assert installed == [client]
    encoder.connected(client)
    frame = np.zeros((2, 2, 3), np.uint8)
    assert encoder.embed_images([frame, frame]).shape == (2, 2)
    client.down = True
    with pytest.raises(EncoderUnavailableError, match="unreachable: connection refused"):
        encoder.embed_images([frame])
    client.down = False
    with pytest.raises(EncoderUnavailableError, match="not answering"):
        encoder.embed_images([frame])  # the gate is closed: nothing is sent, nothing queues
    assert client.sent == 2
    health = encoder.health(configured=True)
    assert health is not None and health.was_connected and "connection refused" in health.problem
    time.sleep(encoder.gate.delay_s() + 0.01)
    assert encoder.embed_image(frame).tolist() == [1.0, 0.0]
    health = encoder.health(configured=True, last_processed=time.monotonic())
    assert health is not None and health.problem == "" and health.unprocessed_s < 1.0


def test_a_node_whose_server_is_down_warns_and_keeps_retrying(start_node, ros_helper):
    name = "robot_down"
    diagnostics = ros_helper.collect(DiagnosticArray, "/diagnostics")
    node = start_node(["-r", f"__node:={name}", "-p", "backend:=triton",
                       "-p", f"triton_url:={URL}", "-p", "triton_timeout_s:=1.0",
                       "-p", f"recognizers:=['{DEFAULT_RECOGNIZERS}']",
                       "-p", f"image_topic:=/{name}/image"])
    ros_helper.wait_for(lambda: any(
        status.level == DiagnosticStatus.WARN and "not connected yet, retrying" in status.message
        for array in list(diagnostics) for status in array.status
        if status.name == f"{name}: model"), 60, what="the not-connected warning")
    assert node.alive(), node.output()[-3000:]
    assert "Traceback" not in node.output(), node.output()[-3000:]
