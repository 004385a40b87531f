"""Two cameras in one installed state_recognizer (``image_topics``) over real DDS.

One node with cameras ``front`` (named explicitly) and ``rear`` (named after its topic's first
segment) and, beside it, a plain single-camera node on the front camera's topic, both with
the tiny model, the same recognizers and ``consecutive_frames`` 2 (so each camera's own
stability filter shows). Each camera must publish on its own ``/state/<camera>/<name>``
topics what the single-camera node decides on the same frames; a camera that stops goes
stale in ``/diagnostics`` while the other keeps going; a malformed frame on one camera never
touches the other; ``~/recognize`` names the camera of the frame it answers with.
"""

from __future__ import annotations

import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray, DiagnosticStatus
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState
from sensor_msgs.msg import Image
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from ros_support import (
    LATCHED,
    RELIABLE,
    answer_states,
    build_scene,
    image_message,
    launch_node,
    values_of,
)

FRONT_TOPIC = "/cam_front/image_raw"
REAR_TOPIC = "/rear/image_raw"
NODE = "state_recognizer"
SINGLE = "single_recognizer"
NAMES = ("door_open", "light_on", "water_running")


class Harness:
    """Both nodes, the two camera publishers and what the test side received."""

    def __init__(self, helper, multi, single, scene):
        self.helper, self.multi, self.single, self.scene = helper, multi, single, scene
        self.publishers = {"front": helper.node.create_publisher(Image, FRONT_TOPIC, RELIABLE),
                           "rear": helper.node.create_publisher(Image, REAR_TOPIC, RELIABLE)}
        self.aggregates = helper.collect(DiagnosticArray, f"/{NODE}/states", RELIABLE)
        self.single_aggregates = helper.collect(DiagnosticArray, f"/{SINGLE}/states", RELIABLE)
        self.states = {(camera, name): helper.collect(Bool, f"/state/{camera}/{name}", LATCHED)
                       for camera in ("front", "rear") for name in NAMES}
        self.diagnostics = helper.collect(DiagnosticArray, "/diagnostics", RELIABLE)
        self.next_second = 5000

    def publish(self, camera: str, message: Image) -> int:
        self.next_second += 1
        message.header.stamp.sec = self.next_second
        self.publishers[camera].publish(message)
        return self.next_second

    def aggregate(self, messages: list, second: int, *, camera: str | None = None
                  ) -> DiagnosticArray:
        def found():
            return next((array for array in list(messages)
                         if array.header.stamp.sec == second and (
                             camera is None or values_of(array.status[0])["camera"] == camera)),
                        None)
        return self.helper.wait_for(found, 20, what=f"the states of the frame stamped {second}")


def decisions(array: DiagnosticArray) -> dict[str, tuple[str, str]]:
    """Per recognizer: the published state and the per-frame one."""
    return {status.name: (status.message, values_of(status)["raw_state"])
            for status in array.status}


def margins(array: DiagnosticArray) -> dict[str, float]:
    return {status.name: float(values_of(status)["margin"]) for status in array.status}


def status_named(harness: Harness, name: str, predicate, what: str) -> DiagnosticStatus:
    def found():
        for array in reversed(list(harness.diagnostics)):
            for status in array.status:
                if status.name == name and predicate(status):
                    return status
        return None
    return harness.helper.wait_for(found, 15, what=what)


@pytest.fixture(scope="module")
def harness(ros_install, ros_env, ros_helper, tmp_path_factory):
    folder = tmp_path_factory.mktemp("multi_camera_node")
    scene = build_scene()
    recognizers = scene.write(folder / "recognizers")
    common = ["-p", f"recognizers:=['{recognizers}']",
              "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                           / "model_configs" / "tiny-random.json"),
              "-p", "device:=cpu", "-p", "image_reliability:=reliable",
              "-p", "stale_input_s:=1.0", "-p", "consecutive_frames:=2"]
    multi = launch_node(ros_install, ros_env, folder, [
        *common, "-p", f"image_topics:=['front:{FRONT_TOPIC}', '{REAR_TOPIC}']"], label="multi")
    single = launch_node(ros_install, ros_env, folder, [
        *common, "-r", f"__node:={SINGLE}", "-p", f"image_topic:={FRONT_TOPIC}",
        "-p", "state_prefix:=/single_state"], label="single")
    harness = Harness(ros_helper, multi, single, scene)
    ros_helper.wait_for(
        lambda: (harness.publishers["front"].get_subscription_count() >= 2
                 and harness.publishers["rear"].get_subscription_count() >= 1)
        or not multi.alive() or not single.alive(), 90, what="both nodes to subscribe")
    assert multi.alive(), multi.output()
    assert single.alive(), single.output()
    yield harness
    for node in (multi, single):
        status = node.stop(signal.SIGTERM)
        assert status == 0, node.output()[-3000:]
        assert "Traceback" not in node.output(), node.output()[-3000:]


def test_each_camera_publishes_on_its_own_topics_what_a_single_camera_node_decides(harness):
    front = ["a", "b", "b", "a", "b", "a", "a"]
    rear = ["b", "b", "a", "a", "a", "b", "a"]
    flips = 0
    for front_key, rear_key in zip(front, rear):
        front_second = harness.publish("front", image_message(harness.scene.frames[front_key],
                                                              seconds=0))
        rear_second = harness.publish("rear", image_message(harness.scene.frames[rear_key],
                                                            seconds=0))
        mine = harness.aggregate(harness.aggregates, front_second, camera="front")
        theirs = harness.aggregate(harness.single_aggregates, front_second)
        assert decisions(mine) == decisions(theirs)
        assert margins(mine) == pytest.approx(margins(theirs), abs=1e-5)
        assert [values_of(status)["camera"] for status in mine.status] == ["front"] * 3
        rear_states = harness.aggregate(harness.aggregates, rear_second, camera="rear")
        expected = harness.scene.expected(rear_key)
        for status in rear_states.status:
            assert values_of(status)["raw_state"] == (
                "true" if expected[status.name][0] else "false")
        flips += decisions(mine)["door_open"][0] != decisions(mine)["door_open"][1]
        for camera, array in (("front", mine), ("rear", rear_states)):
            for status in array.status:
                received = harness.states[(camera, status.name)]
                wanted = status.message == "true"
                harness.helper.wait_for(
                    lambda received=received, wanted=wanted: received and (
                        received[-1].data is wanted), 10,
                    what=f"/state/{camera}/{status.name} to follow ~/states")
    assert flips > 0, "consecutive_frames 2 must hold a change back at least once"


def test_a_camera_that_stops_goes_stale_while_the_other_keeps_going(harness):
    for _ in range(12):
        second = harness.publish("front", image_message(harness.scene.frames["a"], seconds=0))
        harness.aggregate(harness.aggregates, second, camera="front")
        time.sleep(0.15)
    stale = status_named(harness, f"{NODE}: rear input",
                         lambda status: "stale" in status.message, "rear to go stale")
    assert stale.level == DiagnosticStatus.WARN and values_of(stale)["topic"] == REAR_TOPIC
    live = status_named(harness, f"{NODE}: front input",
                        lambda status: status.level == DiagnosticStatus.OK,
                        "front to be live")
    assert "frames/s processed" in live.message and int(values_of(live)["frames_processed"]) > 7


def test_a_malformed_frame_on_one_camera_never_affects_the_other(harness):
    broken = image_message(harness.scene.frames["b"], seconds=0)
    broken.data = bytes(broken.data[: len(broken.data) // 2])
    harness.publish("rear", broken)
    second = harness.publish("front", image_message(harness.scene.frames["b"], seconds=0))
    front = harness.aggregate(harness.aggregates, second, camera="front")
    assert values_of(front.status[0])["raw_state"] == (
        "true" if harness.scene.expected("b")["door_open"][0] else "false")
    rear = status_named(harness, f"{NODE}: rear input",
                        lambda status: values_of(status)["bad_messages"] == "1",
                        "the bad rear frame counted")
    assert values_of(rear)["bad_data"] == "1"
    front_input = status_named(harness, f"{NODE}: front input", lambda status: True, "front")
    assert values_of(front_input)["bad_messages"] == "0"
    recovered = harness.publish("rear", image_message(harness.scene.frames["a"], seconds=0))
    harness.aggregate(harness.aggregates, recovered, camera="rear")
    assert harness.multi.alive()
    assert "bad image skipped" in harness.multi.output()


def test_recognize_answers_with_the_next_frame_of_any_camera_and_names_it(harness):
    client = harness.helper.node.create_client(Trigger, f"/{NODE}/recognize")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(Trigger.Request())
    time.sleep(0.3)
    assert not future.done(), "answered before a fresh frame arrived"
    second = harness.publish("rear", image_message(harness.scene.frames["b"], seconds=0))
    harness.helper.wait_for(future.done, 10, what="the ~/recognize answer")
    response = future.result()
    harness.helper.node.destroy_client(client)
    assert response.success, response.message
    answer = answer_states(response.message)
    assert answer["camera"] == "rear" and answer["stamp"]["sec"] == second
    assert set(answer["states"]) == set(NAMES)
    assert answer["states"]["door_open"]["raw_state"] is harness.scene.expected("b")[
        "door_open"][0]


def test_two_topics_that_would_share_a_camera_name_exit_2_saying_how_to_name_them(
        start_node, ros_install):
    node = start_node(["-p", "image_topics:=['/head/left', '/head/right']",
                       "-p", "model_config:=" + str(
                           ros_install.site_packages / "clip_state_recognition"
                           / "model_configs" / "tiny-random.json"), "-p", "device:=cpu"])
    assert node.wait_exit(90) == 2
    output = node.output()
    assert "image_topics" in output and "'left:/head/left'" in output
    assert "Traceback" not in output


def test_deactivated_the_node_unsubscribes_every_camera_and_activated_takes_them_again(
        harness):
    def change(transition: int) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition))
        return harness.helper.call(ChangeState, f"/{NODE}/change_state", request,
                                   timeout=30).success

    assert change(Transition.TRANSITION_DEACTIVATE)
    harness.helper.wait_for(
        lambda: harness.publishers["rear"].get_subscription_count() == 0
        and harness.publishers["front"].get_subscription_count() == 1, 10,
        what="the multi-camera node to unsubscribe both cameras")
    assert change(Transition.TRANSITION_ACTIVATE)
    harness.helper.wait_for(
        lambda: harness.publishers["rear"].get_subscription_count() == 1
        and harness.publishers["front"].get_subscription_count() == 2, 10,
        what="the multi-camera node to subscribe both cameras again")
    for camera in ("front", "rear"):
        second = harness.publish(camera, image_message(harness.scene.frames["a"], seconds=0))
        harness.aggregate(harness.aggregates, second, camera=camera)
