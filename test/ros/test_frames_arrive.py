"""Frames arrive with the node's defaults: best-effort and reliable cameras, 640x480 and 1080p.

The node runs with its default parameters (topic ``image``, ``image_reliability``
``best_available``), started before any camera, so the middleware first resolves its
subscription as reliable. A best-effort camera must still be matched (the node
re-subscribes), and once a reliable camera replaces it the node must process every one of
its frames at 10 Hz (the tiny model is never the bottleneck).
"""

from __future__ import annotations

import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
from rclpy.qos import HistoryPolicy, QoSProfile, ReliabilityPolicy
from sensor_msgs.msg import Image

from ros_support import RELIABLE, build_scene, frame, image_message, values_of

NODE = "/state_recognizer"
DEFAULT_TOPIC = "/image"
BEST_EFFORT = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                         reliability=ReliabilityPolicy.BEST_EFFORT)
# A reliable writer with KEEP_LAST drops a sample from its history once ``depth`` newer ones
# were written, acknowledged or not, and Fast DDS repairs a lost fragment only after its next
# heartbeat (every 3 s by default). Depth 5 at 10 Hz (0.5 s) lost one 640x480 frame of 100 in
# a CI run on two busy cores, depth 40 (4 s) three 1080p frames of 100 in another (the robot
# stack's run: repairs of 6 MB frames sent as UDP fragments take longer). The camera keeps
# the whole stream of each test (100 frames), so no frame is dropped before the node has it:
# a missing frame is the node's.
STREAM_FRAMES = 100
CAMERA_RELIABLE = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=STREAM_FRAMES,
                             reliability=ReliabilityPolicy.RELIABLE)


@pytest.fixture(scope="module")
def default_node(ros_install, ros_env, ros_helper, tmp_path_factory):
    from ros_support import launch_node

    folder = tmp_path_factory.mktemp("frames_arrive")
    recognizers = build_scene().write(folder / "recognizers")
    node = launch_node(ros_install, ros_env, folder, [
        "-p", f"recognizers:=['{recognizers}']",
        "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                     / "model_configs" / "tiny-random.json"),
        "-p", "device:=cpu"], label="defaults")
    ros_helper.wait_for(lambda: f"{NODE}/recognize" in dict(
        ros_helper.node.get_service_names_and_types()) or not node.alive(), 90,
        what="the node's services")
    assert node.alive(), node.output()
    yield node
    node.stop()


def node_reliability(helper) -> ReliabilityPolicy | None:
    """The node's image subscription's reliability as the middleware resolved it."""
    found = [info.qos_profile.reliability
             for info in helper.node.get_subscriptions_info_by_topic(DEFAULT_TOPIC)
             if info.node_name == "state_recognizer"]
    return found[0] if len(found) == 1 else None


def stream(helper, publisher, image: Image, *, count: int, first_second: int) -> list[int]:
    """Publish ``count`` frames at 10 Hz with stamps from ``first_second``; their stamps."""
    seconds = []
    started = time.monotonic()
    for index in range(count):
        image.header.stamp.sec = first_second + index
        publisher.publish(image)
        seconds.append(first_second + index)
        time.sleep(max(0.0, started + (index + 1) * 0.1 - time.monotonic()))
    return seconds


def processed(aggregates: list[DiagnosticArray], seconds: list[int]) -> set[int]:
    wanted = set(seconds)
    return {array.header.stamp.sec for array in list(aggregates)} & wanted


def input_counters(diagnostics) -> dict[str, str] | None:
    """The node's latest ``input`` status values on ``/diagnostics``, if any came."""
    inputs = [status for array in list(diagnostics)[-2:] for status in array.status
              if status.name == "state_recognizer: input"]
    return values_of(inputs[-1]) if inputs else None


def frames_processed(diagnostics) -> int:
    values = input_counters(diagnostics)
    return int(values["frames_processed"]) if values else 0


def every_frame(helper, aggregates, diagnostics, sent: list[int], timeout: float,
                what: str, *, processed_before: int) -> None:
    """Wait until every frame in ``sent`` was processed; fail with the node's counters.

    A frame counts as processed when its ``~/states`` aggregate arrived, or when the node's
    own ``frames_processed`` counter has grown by every sent frame since ``processed_before``:
    ``~/states`` is a reliable depth-10 topic, so a sample whose UDP packet is lost can be
    overwritten before Fast DDS repairs it (the same loss the camera's depth avoids), and then
    the test, not the node, missed the frame.
    """
    deadline = time.monotonic() + timeout

    def all_done() -> bool:
        return (len(processed(aggregates, sent)) == len(sent)
                or frames_processed(diagnostics) - processed_before >= len(sent))

    while time.monotonic() < deadline and not all_done():
        time.sleep(0.05)
    if not all_done():
        done = processed(aggregates, sent)
        pytest.fail(f"{len(done)} of {len(sent)} {what} processed; missing "
                    f"{sorted(set(sent) - done)[:20]}; node's input status: "
                    f"{input_counters(diagnostics)}")


def settled_processed(helper, diagnostics) -> int:
    """The node's ``frames_processed`` once two input statuses in a row agree on it."""
    helper.wait_for(lambda: input_counters(diagnostics) is not None, 20, what="an input status")
    last = -1
    deadline = time.monotonic() + 10
    while time.monotonic() < deadline:
        count = len(diagnostics)
        helper.wait_for(lambda count=count: len(diagnostics) > count, 10,
                        what="the next /diagnostics")
        now = frames_processed(diagnostics)
        if now == last:
            return now
        last = now
    return last


def camera(helper, qos: QoSProfile, wanted: ReliabilityPolicy):
    """A camera publisher on the default topic, once the node matched it as ``wanted``."""
    publisher = helper.node.create_publisher(Image, DEFAULT_TOPIC, qos)
    helper.wait_for(lambda: publisher.get_subscription_count() == 1
                    and node_reliability(helper) == wanted, 30,
                    what=f"the node to match the camera {wanted.name.lower()}")
    return publisher


def test_a_best_effort_camera_is_matched_and_a_reliable_one_loses_no_frame(default_node,
                                                                         ros_helper):
    helper = ros_helper
    aggregates = helper.collect(DiagnosticArray, f"{NODE}/states", RELIABLE)
    diagnostics = helper.collect(DiagnosticArray, "/diagnostics", RELIABLE)
    image = image_message(frame(3, 480, 640), seconds=0)
    helper.wait_for(lambda: node_reliability(helper) is not None, 20,
                    what="the node's image subscription")
    assert node_reliability(helper) == ReliabilityPolicy.RELIABLE, \
        "best_available with no publisher yet should resolve reliable"

    best_effort = camera(helper, BEST_EFFORT, ReliabilityPolicy.BEST_EFFORT)
    sent = stream(helper, best_effort, image, count=30, first_second=1000)
    helper.wait_for(lambda: processed(aggregates, sent), 10,
                    what="any frame of the best-effort camera")
    helper.node.destroy_publisher(best_effort)
    assert "a best-effort publisher(s): subscribed best_effort" in default_node.output()

    reliable = camera(helper, CAMERA_RELIABLE, ReliabilityPolicy.RELIABLE)
    before = settled_processed(helper, diagnostics)
    sent = stream(helper, reliable, image, count=STREAM_FRAMES, first_second=2000)
    every_frame(helper, aggregates, diagnostics, sent, 30, "640x480 reliable frames",
                processed_before=before)
    status = helper.wait_for(lambda: next((
        s for array in list(diagnostics)[-2:] for s in array.status
        if s.name == "state_recognizer: input"), None), 10, what="the input status")
    assert values_of(status)["reliability"] == "reliable"
    assert values_of(status)["topic"] == DEFAULT_TOPIC
    helper.node.destroy_publisher(reliable)


def test_every_1080p_frame_of_a_reliable_camera_is_processed(default_node, ros_helper):
    helper = ros_helper
    aggregates = helper.collect(DiagnosticArray, f"{NODE}/states", RELIABLE)
    diagnostics = helper.collect(DiagnosticArray, "/diagnostics", RELIABLE)
    reliable = camera(helper, CAMERA_RELIABLE, ReliabilityPolicy.RELIABLE)
    before = settled_processed(helper, diagnostics)
    sent = stream(helper, reliable, image_message(frame(4, 1080, 1920), seconds=0),
                  count=STREAM_FRAMES, first_second=3000)
    every_frame(helper, aggregates, diagnostics, sent, 60, "1080p reliable frames",
                processed_before=before)
    helper.node.destroy_publisher(reliable)
