"""``clip-state replay`` publishes a bag's images over real DDS, in order, with /clock."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

rclpy = pytest.importorskip("rclpy")

from rclpy.qos import QoSProfile, ReliabilityPolicy  # noqa: E402
from rosgraph_msgs.msg import Clock  # noqa: E402
from sensor_msgs.msg import CompressedImage, Image  # noqa: E402

from clip_state_recognition.bags import bag_files as bags  # noqa: E402
from clip_state_recognition.core.image_decode import decode_image_message  # noqa: E402

START_NS = 1_700_000_000_000_000_000
PERIOD_NS = 100_000_000
COUNT = 8


def _frames():
    for index in range(COUNT):
        yield START_NS + index * PERIOD_NS, np.full((32, 48, 3), 30 * index, np.uint8), "cam"


def test_replay_publishes_every_frame_in_order_with_clock(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _frames(), topic="/bag/image/compressed", encoding="png",
                         compressed=True)
    rclpy.init()
    node = rclpy.create_node("replay_test_listener")
    received: list[tuple[int, int]] = []
    clocks: list[int] = []
    try:
        node.create_subscription(
            CompressedImage, "/test/image",
            lambda message: received.append((bags.header_stamp_ns(message),
                                             int(decode_image_message(message)[0, 0, 0]))),
            # Reliable, like the replayer's publishers: it waits for the acknowledgement of
            # every frame before it exits, so the last one is not lost with the process.
            QoSProfile(depth=COUNT, reliability=ReliabilityPolicy.RELIABLE))
        node.create_subscription(
            Clock, "/clock",
            lambda message: clocks.append(message.clock.sec * 1_000_000_000
                                          + message.clock.nanosec), 10)
        process = subprocess.Popen(
            [sys.executable, "-m", "clip_state_recognition.ros.replay_node", str(bag),
             "--rate", "4", "--clock", "50", "--wait-for-subscribers", "1",
             "--ros-args", "-r", "/bag/image/compressed:=/test/image"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 60
        while process.poll() is None and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
        output = process.communicate(timeout=10)[0]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    assert process.returncode == 0, output
    assert f"done: {COUNT} messages" in output
    assert received == [(START_NS + index * PERIOD_NS, 30 * index) for index in range(COUNT)]
    assert clocks, "no /clock message arrived"
    assert clocks == sorted(clocks)
    assert START_NS <= clocks[0] and clocks[-1] <= START_NS + (COUNT + 2) * PERIOD_NS


def test_replay_start_and_stop_play_only_that_window_of_the_bag(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _frames(), topic="/window/image")
    rclpy.init()
    node = rclpy.create_node("replay_window_listener")
    received: list[int] = []
    try:
        node.create_subscription(
            Image, "/window/image", lambda message: received.append(
                bags.header_stamp_ns(message)),
            QoSProfile(depth=COUNT, reliability=ReliabilityPolicy.RELIABLE))
        process = subprocess.Popen(
            [sys.executable, "-m", "clip_state_recognition.ros.replay_node", str(bag),
             "--rate", "4", "--wait-for-subscribers", "1", "--start", "0.2", "--stop", "0.6"],
            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
        deadline = time.monotonic() + 60
        while process.poll() is None and time.monotonic() < deadline:
            rclpy.spin_once(node, timeout_sec=0.05)
        for _ in range(20):
            rclpy.spin_once(node, timeout_sec=0.05)
        output = process.communicate(timeout=10)[0]
    finally:
        node.destroy_node()
        rclpy.try_shutdown()
    assert process.returncode == 0, output
    assert "done: 4 messages" in output
    assert received == [START_NS + index * PERIOD_NS for index in (2, 3, 4, 5)]


def test_replay_of_a_missing_topic_fails_with_one_line(tmp_path):
    bag = tmp_path / "bag"
    bags.write_image_bag(bag, _frames(), topic="/cam")
    result = subprocess.run(
        [sys.executable, "-m", "clip_state_recognition.ros.replay_node", str(bag),
         "--topic", "/nope"], capture_output=True, text=True, timeout=60)
    assert result.returncode == 2
    assert ("no topic '/nope'; its topics: /cam (sensor_msgs/msg/Image); pass one of its "
            "image topics (/cam) with --topic") in result.stderr
    assert len(result.stderr.strip().splitlines()) == 1
