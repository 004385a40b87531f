"""The installed state_recognizer over real DDS: states, scores, aggregate, services, params.

One node (tiny random-init model, three recognizers whose thresholds sit around two test
frames' scores) serves every test of this module; it is stopped with SIGTERM at the end and
must exit 0 without a traceback.
"""

from __future__ import annotations

import re
import signal
import time
from collections.abc import Iterator
from contextlib import contextmanager
from pathlib import Path

import numpy as np
import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from rcl_interfaces.msg import Parameter as ParameterMessage
from rcl_interfaces.msg import ParameterType, ParameterValue
from rcl_interfaces.srv import DescribeParameters, SetParameters
from sensor_msgs.msg import Image
from std_msgs.msg import Bool, Float32
from std_srvs.srv import Trigger

from ros_support import (
    FRAME_ID,
    LATCHED,
    RELIABLE,
    answer_states,
    build_scene,
    image_message,
    launch_node,
    tiny_recognizer,
    values_of,
    with_threshold,
)


TOPIC = "/camera/image_raw"
NODE = "/state_recognizer"
NAMES = ("door_open", "light_on", "water_running")


class Harness:
    """The running node, the test publisher and everything the test side received."""

    def __init__(self, helper, node, scene, folder: Path):
        self.helper = helper
        self.node = node
        self.scene = scene
        self.folder = folder
        self.publisher = helper.node.create_publisher(Image, TOPIC, RELIABLE)
        self.aggregates = helper.collect(DiagnosticArray, f"{NODE}/states", RELIABLE)
        self.states = {name: helper.collect(Bool, f"/state/{name}", LATCHED) for name in NAMES}
        self.scores = {name: helper.collect(Float32, f"/state/{name}/score", LATCHED)
                       for name in NAMES}
        self.diagnostics = helper.collect(DiagnosticArray, "/diagnostics", RELIABLE)
        self.next_second = 1000

    def publish(self, message: Image) -> int:
        """Publish a frame with a fresh stamp; returns the stamp's seconds."""
        self.next_second += 1
        message.header.stamp.sec = self.next_second
        self.publisher.publish(message)
        return self.next_second

    def send(self, message: Image, *, timeout: float = 20.0) -> DiagnosticArray:
        """Publish a frame with a fresh stamp; returns the node's aggregate for it."""
        second = self.publish(message)
        return self.helper.wait_for(
            lambda: next((array for array in list(self.aggregates)
                          if array.header.stamp.sec == second), None),
            timeout, what=f"the aggregate of the frame stamped {second}")

    def send_rgb(self, key: str, **options) -> DiagnosticArray:
        return self.send(image_message(self.scene.frames[key], seconds=0, **options))


@pytest.fixture(scope="module")
def harness(ros_install, ros_env, ros_helper, tmp_path_factory):
    folder = tmp_path_factory.mktemp("recognizer_node")
    scene = build_scene()
    recognizers = scene.write(folder / "recognizers")
    node = launch_node(ros_install, ros_env, folder, [
        "-p", f"image_topic:={TOPIC}",
        "-p", f"recognizers:=['{recognizers}']",
        "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                     / "model_configs" / "tiny-random.json"),
        "-p", "device:=cpu", "-p", "image_reliability:=reliable",
        "-p", "recognize_timeout_s:=2", "-p", "stale_input_s:=1.0", "-p", "max_rate_hz:=0"],
        label="main")
    harness = Harness(ros_helper, node, scene, folder)
    ros_helper.wait_for(lambda: "/state_recognizer/recognize" in dict(
        ros_helper.node.get_service_names_and_types()) or not node.alive(), 90,
        what="the node's services")
    assert node.alive(), node.output()
    ros_helper.wait_for(lambda: harness.publisher.get_subscription_count() > 0, 20,
                        what="the node to subscribe the camera")
    yield harness
    status = node.stop(signal.SIGTERM)
    output = node.output()
    assert status == 0, output[-3000:]
    assert "Traceback" not in output, output[-3000:]


def latest(messages: list, count_before: int, timeout: float, helper, what: str):
    helper.wait_for(lambda: len(messages) > count_before, timeout, what=what)
    return messages[-1]


def test_every_recognizer_publishes_the_expected_state_and_score(harness):
    for key, options in (("a", {}), ("b", {"encoding": "bgr8", "row_padding": 8}),
                         ("a", {"encoding": "rgba8", "row_padding": 4})):
        before = {name: len(harness.states[name]) for name in NAMES}
        scores_before = {name: len(harness.scores[name]) for name in NAMES}
        aggregate = harness.send_rgb(key, **options)
        expected = harness.scene.expected(key)
        assert aggregate.header.frame_id == FRAME_ID
        assert [status.name for status in aggregate.status] == list(NAMES)
        for status in aggregate.status:
            state, margin = expected[status.name]
            values = values_of(status)
            assert status.message == ("true" if state else "false")
            assert float(values["margin"]) == pytest.approx(margin, abs=1e-4)
            assert float(values["threshold"]) == harness.scene.recognizers[
                status.name].threshold
            published = latest(harness.states[status.name], before[status.name], 10,
                               harness.helper, f"/state/{status.name}")
            assert published.data is state
            score = latest(harness.scores[status.name], scores_before[status.name], 10,
                           harness.helper, f"/state/{status.name}/score")
            assert score.data == pytest.approx(margin, abs=1e-4)
    assert harness.scene.expected("a")["door_open"][0] != \
        harness.scene.expected("b")["door_open"][0]


def test_aggregate_carries_the_frame_header(harness):
    message = image_message(harness.scene.frames["b"], seconds=0)
    message.header.stamp.nanosec = 123456789
    message.header.frame_id = "another_frame"
    aggregate = harness.send(message)
    assert aggregate.header.stamp.sec == message.header.stamp.sec
    assert aggregate.header.stamp.nanosec == 123456789
    assert aggregate.header.frame_id == "another_frame"


def test_a_late_subscriber_receives_the_current_state_at_once(harness):
    harness.send_rgb("b")
    expected = harness.scene.expected("b")
    late = harness.helper.collect(Bool, "/state/door_open", LATCHED)
    latched = latest(late, 0, 10, harness.helper, "the latched door_open state")
    assert latched.data is expected["door_open"][0]
    assert len(late) == 1


def test_recognize_answers_with_the_next_fresh_frame(harness):
    harness.send_rgb("a")
    client = harness.helper.node.create_client(Trigger, f"{NODE}/recognize")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(Trigger.Request())
    time.sleep(0.3)
    assert not future.done(), "answered before a fresh frame arrived"
    harness.send_rgb("b")
    harness.helper.wait_for(future.done, 10, what="the ~/recognize answer")
    response = future.result()
    harness.helper.node.destroy_client(client)
    assert response.success, response.message
    answer = answer_states(response.message)
    assert answer["stamp"]["sec"] == harness.next_second
    expected = harness.scene.expected("b")
    assert set(answer["states"]) == set(NAMES)
    for name, (state, margin) in expected.items():
        assert answer["states"][name]["state"] is state
        assert answer["states"][name]["margin"] == pytest.approx(margin, abs=1e-4)


def test_recognize_without_frames_fails_with_a_clear_message(harness):
    response = harness.helper.call(Trigger, f"{NODE}/recognize", Trigger.Request())
    assert not response.success
    assert TOPIC in response.message and "within 2 s" in response.message


def test_reload_rereads_the_files_and_encodes_no_cached_prompt(harness):
    recognizers = harness.scene.recognizers
    path = harness.folder / "recognizers" / "water_running.yaml"
    original = path.read_text()
    try:
        path.write_text(with_threshold(recognizers["water_running"], -10.0))
        response = harness.helper.call(Trigger, f"{NODE}/reload", Trigger.Request())
        assert response.success, response.message
        assert "3 recognizer(s)" in response.message
        assert "0 newly encoded" in response.message
        aggregate = harness.send_rgb("a")
        water = next(s for s in aggregate.status if s.name == "water_running")
        assert water.message == "true" and float(values_of(water)["threshold"]) == -10.0
    finally:
        path.write_text(original)
        assert harness.helper.call(Trigger, f"{NODE}/reload", Trigger.Request()).success
    aggregate = harness.send_rgb("a")
    water = next(s for s in aggregate.status if s.name == "water_running")
    assert water.message == "false"


def set_parameter(harness, name: str, value: ParameterValue):
    request = SetParameters.Request(parameters=[ParameterMessage(name=name, value=value)])
    return harness.helper.call(SetParameters, f"{NODE}/set_parameters", request).results[0]


def strings(values: list[str]) -> ParameterValue:
    return ParameterValue(type=ParameterType.PARAMETER_STRING_ARRAY, string_array_value=values)


def test_changing_the_recognizers_parameter_reloads(harness):
    extra = harness.folder / "extra"
    extra.mkdir(exist_ok=True)
    drawer = tiny_recognizer("drawer_open", ["an open drawer", "an open door"], [1.0, 0.5],
                             -10.0)
    (extra / "drawer_open.yaml").write_text(with_threshold(drawer, -10.0))
    original = str(harness.folder / "recognizers" / "door_open.yaml")
    drawer_states = harness.helper.collect(Bool, "/state/drawer_open", LATCHED)
    result = set_parameter(harness, "recognizers", strings([original, str(extra)]))
    assert result.successful, result.reason
    aggregate = harness.send_rgb("a")
    assert [status.name for status in aggregate.status] == ["door_open", "drawer_open"]
    assert latest(drawer_states, 0, 10, harness.helper, "/state/drawer_open").data is True

    refused = set_parameter(harness, "recognizers", strings([str(harness.folder / "none")]))
    assert not refused.successful and "no valid recognizer" in refused.reason
    assert [s.name for s in harness.send_rgb("a").status] == ["door_open", "drawer_open"]

    restored = set_parameter(harness, "recognizers",
                             strings([str(harness.folder / "recognizers")]))
    assert restored.successful, restored.reason
    assert [s.name for s in harness.send_rgb("a").status] == list(NAMES)


def test_stability_parameters_hold_a_change_for_n_frames(harness):
    harness.send_rgb("a")
    a_state = harness.scene.expected("a")["door_open"][0]
    frames = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=3)
    assert set_parameter(harness, "stability.door_open.consecutive_frames", frames).successful
    try:
        seen = []
        for _ in range(3):
            aggregate = harness.send_rgb("b")
            door = next(s for s in aggregate.status if s.name == "door_open")
            seen.append((values_of(door)["state"], values_of(door)["raw_state"]))
        held = "true" if a_state else "false"
        flipped = "false" if a_state else "true"
        assert seen == [(held, flipped), (held, flipped), (flipped, flipped)]
    finally:
        default = ParameterValue(type=ParameterType.PARAMETER_INTEGER, integer_value=0)
        set_parameter(harness, "stability.door_open.consecutive_frames", default)


def test_parameters_have_descriptors_and_read_only_ones_refuse_changes(harness):
    names = ["model_name", "device", "image_topic", "max_rate_hz", "hysteresis",
             "consecutive_frames", "recognizers", "image_reliability", "publish_scores",
             "state_prefix", "model_pretrained", "model_checkpoint", "model_config",
             "precision", "compressed", "autostart"]
    response = harness.helper.call(DescribeParameters, f"{NODE}/describe_parameters",
                                   DescribeParameters.Request(names=names))
    by_name = {descriptor.name: descriptor for descriptor in response.descriptors}
    assert set(by_name) == set(names)
    assert all(descriptor.description for descriptor in by_name.values())
    for name in ("model_name", "device", "image_topic", "precision", "state_prefix",
                 "autostart", "image_reliability"):
        assert by_name[name].read_only, name
    assert not by_name["recognizers"].read_only
    assert by_name["max_rate_hz"].floating_point_range[0].to_value > 0
    assert by_name["consecutive_frames"].integer_range[0].from_value == 1
    refused = set_parameter(harness, "device", ParameterValue(
        type=ParameterType.PARAMETER_STRING, string_value="cuda"))
    assert not refused.successful
    out_of_range = set_parameter(harness, "hysteresis", ParameterValue(
        type=ParameterType.PARAMETER_DOUBLE, double_value=-1.0))
    assert not out_of_range.successful and "out of range" in out_of_range.reason
    integer_out_of_range = set_parameter(harness, "hysteresis", ParameterValue(
        type=ParameterType.PARAMETER_INTEGER, integer_value=5))
    assert not integer_out_of_range.successful and "[0, 1]" in integer_out_of_range.reason
    not_a_number = set_parameter(harness, "max_rate_hz", ParameterValue(
        type=ParameterType.PARAMETER_STRING, string_value="fast"))
    assert not not_a_number.successful and "must be a number" in not_a_number.reason
    integer = set_parameter(harness, "max_rate_hz", ParameterValue(
        type=ParameterType.PARAMETER_INTEGER, integer_value=0))
    assert integer.successful, integer.reason


def diagnostics_status(harness, suffix: str, predicate=lambda status: True,
                       timeout: float = 10.0) -> DiagnosticStatus:
    count = len(harness.diagnostics)

    def find():
        for array in list(harness.diagnostics)[count:]:
            for status in array.status:
                if status.name == f"state_recognizer: {suffix}" and predicate(status):
                    return status
        return None
    return harness.helper.wait_for(find, timeout, what=f"diagnostics '{suffix}'")


def test_diagnostics_report_counts_model_states_and_stale_input(harness):
    count = len(harness.diagnostics)
    live = None
    deadline = time.monotonic() + 20
    while live is None and time.monotonic() < deadline:
        harness.send_rgb("a")
        time.sleep(0.2)
        live = next((status for array in list(harness.diagnostics)[count:]
                     for status in array.status if status.name == "state_recognizer: input"
                     and status.level == DiagnosticStatus.OK), None)
    assert live is not None, "no OK input status while frames were flowing"
    values = values_of(live)
    assert int(values["frames_processed"]) >= 3
    assert float(values["processed_rate_hz"]) > 0
    assert float(values["latency_median_ms"]) > 0
    model = diagnostics_status(harness, "model")
    assert values_of(model)["model"] == "tiny-random (random init)"
    assert values_of(model)["device"] == "cpu"
    door = diagnostics_status(harness, "door_open")
    assert door.message == ("true" if harness.scene.expected("a")["door_open"][0]
                            else "false")
    assert float(values_of(door)["age_s"]) >= 0
    stale = diagnostics_status(harness, "input", lambda status: "stale" in status.message)
    assert stale.level == DiagnosticStatus.WARN


def counters(harness) -> dict[str, int]:
    status = diagnostics_status(harness, "input")
    return {key: int(value) for key, value in values_of(status).items()
            if key.startswith("frames_")}


@contextmanager
def max_rate(harness, rate_hz: float) -> Iterator[None]:
    """Run the body with the node's max_rate_hz set to ``rate_hz``, then unlimited again."""
    def set_rate(value: float) -> None:
        number = ParameterValue(type=ParameterType.PARAMETER_DOUBLE, double_value=value)
        assert set_parameter(harness, "max_rate_hz", number).successful
    set_rate(rate_hz)
    try:
        yield
    finally:
        set_rate(0.0)


def test_frames_published_faster_than_processed_are_skipped_counted_and_newest_kept(harness):
    with max_rate(harness, 2.0):
        before = counters(harness)
        harness.send_rgb("a")  # starts a 0.5 s gap before the node takes the next frame
        message = image_message(harness.scene.frames["b"], seconds=0)
        for _ in range(40):  # 40 frames in about 0.2 s
            newest = harness.publish(message)
            time.sleep(0.005)
        harness.helper.wait_for(lambda: any(array.header.stamp.sec == newest
                                            for array in list(harness.aggregates)), 10,
                                what="the aggregate of the newest frame")
        time.sleep(1.2)
        after = counters(harness)
    processed = after["frames_processed"] - before["frames_processed"]
    assert after["frames_received"] - before["frames_received"] == 41, (before, after)
    assert 2 <= processed <= 4, (before, after)  # "a", the newest, maybe one in between
    assert after["frames_dropped"] - before["frames_dropped"] == 41 - processed


def test_a_slow_max_rate_still_sees_the_input_alive(harness):
    with max_rate(harness, 0.25):
        before = counters(harness)
        message = image_message(harness.scene.frames["a"], seconds=0)
        count = len(harness.diagnostics)
        for _ in range(35):  # 10 Hz for 3.5 s: more than the 1 s stale_input_s of this node
            harness.publish(message)
            time.sleep(0.1)
        inputs = [status for array in list(harness.diagnostics)[count:]
                  for status in array.status if status.name == "state_recognizer: input"]
        after = counters(harness)
    assert len(inputs) >= 2
    assert all(status.level == DiagnosticStatus.OK for status in inputs[1:]), \
        [status.message for status in inputs]
    assert after["frames_processed"] - before["frames_processed"] <= 2, (before, after)


def bad_image(kind: int, rng: np.random.Generator) -> Image:
    """One malformed Image of a dozen kinds."""
    good = image_message(np.zeros((6, 8, 3), np.uint8), seconds=1)
    kinds = [
        lambda: setattr(good, "encoding", "32FC1"),
        lambda: setattr(good, "encoding", ""),
        lambda: setattr(good, "encoding", "jpeg"),
        lambda: setattr(good, "height", 0),
        lambda: setattr(good, "width", 0),
        lambda: setattr(good, "step", 3),
        lambda: setattr(good, "step", good.step + 1),
        lambda: setattr(good, "data", bytes(good.data)[:int(rng.integers(0, len(good.data)))]),
        lambda: setattr(good, "data", bytes(good.data) + b"\x00" * int(rng.integers(1, 50))),
        lambda: (setattr(good, "height", 100000), setattr(good, "width", 100000)),
        lambda: (setattr(good, "encoding", "yuv422"), setattr(good, "width", 7)),
        lambda: (setattr(good, "encoding", "mono16"), setattr(good, "step", 15)),
    ]
    kinds[kind % len(kinds)]()
    return good


def test_fuzzed_images_never_stop_the_node(harness):
    rng = np.random.default_rng(11)
    bad_sent = 0
    for round_index in range(50):
        for _ in range(21):
            harness.publisher.publish(bad_image(bad_sent, rng))
            bad_sent += 1
            time.sleep(0.002)
        aggregate = harness.send_rgb("a" if round_index % 2 else "b")
        assert len(aggregate.status) == 3
    assert bad_sent >= 1000
    assert harness.node.alive()
    status = diagnostics_status(harness, "input", lambda s: int(
        values_of(s)["bad_messages"]) > 0)
    values = {key: int(value) for key, value in values_of(status).items()
              if key.startswith(("frames_", "bad_", "failed_"))}
    accounted = (values["frames_processed"] + values["bad_messages"]
                 + values["frames_dropped"] + values["failed_frames"])
    assert values["frames_received"] - accounted in (0, 1), values
    assert values["failed_frames"] == 0
    # The node takes the newest message when it is free, so some bad ones are skipped
    # (counted as dropped); most must still have gone through the decoder.
    assert values["bad_messages"] >= bad_sent // 3, values
    output = harness.node.output()
    # Which malformed message is decoded first depends on which ones the depth-1 image history
    # dropped, so any of the unsupported encodings may be the one named.
    assert re.search(rf"bad image skipped: {re.escape(TOPIC)}: encoding: '[^']*' is not "
                     "supported", output), output
    warnings = output.count("bad image skipped")
    assert 0 < warnings < bad_sent / 10, "bad-image warnings are not throttled"
