"""View gates in the installed node over real DDS: held where the camera does not see.

``door_open`` carries a gate that takes frame ``a`` as in view and frame ``b`` as out of view
(its thresholds placed between the two frames' scores with the tiny model); ``b`` would also
flip the door's raw state. ``light_on`` is a schema-version-1 file without a gate. One node
watches one camera, another node two cameras (``front``, ``rear``). A subscriber must see:
nothing on ``/state/door_open`` before the door was ever in view, the in-view value once it
is, that value held (not republished) while out of view, ``/state/door_open/in_view`` saying
which, in-view and its age in ``~/states``, ``~/recognize`` and ``/diagnostics``, the gate-less
state published every frame as before, and each camera gated on its own frames.
"""

from __future__ import annotations

import dataclasses
import signal
import time

import pytest
from diagnostic_msgs.msg import DiagnosticArray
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

from clip_state_recognition.core.recognizer_file import Gate, Provenance, save_recognizer

TOPIC = "/gate_camera/image_raw"
FRONT, REAR = "/gate_front/image_raw", "/gate_rear/image_raw"
SINGLE, MULTI = "gated_recognizer", "gated_cameras"
GATE_TEXTS = ["a door", "a wall"]


def gated_scene():
    """The scene of the other ROS tests, with a gate on ``door_open``: ``a`` in view."""
    import torch

    from clip_state_recognition.core.bank import RecognizerBank
    from clip_state_recognition.core.embedding import ClipEmbedder
    from clip_state_recognition.core.model_spec import ModelSpec

    scene = build_scene()
    torch.set_num_threads(1)
    embedder = ClipEmbedder(ModelSpec.tiny_random(), device="cpu")
    door = scene.recognizers["door_open"]
    probe = dataclasses.replace(door, gate=Gate.from_arrays(
        texts=GATE_TEXTS, polarity=[1, -1], weights=[1.0, -1.0], threshold=0.0,
        provenance=Provenance(method="FISHER", fitted=True)))
    bank = RecognizerBank.build([probe], embedder)
    gate_scores = {key: float(bank.evaluate_gated(embedder.embed_image(image)[None, :])[1][0, 0])
                   for key, image in scene.frames.items()}
    sign = 1.0 if gate_scores["a"] > gate_scores["b"] else -1.0
    threshold = sign * (gate_scores["a"] + gate_scores["b"]) / 2
    gate = Gate.from_arrays(texts=GATE_TEXTS, polarity=[1, -1], weights=[sign, -sign],
                            threshold=threshold, provenance=Provenance(method="FISHER",
                                                                       fitted=True))
    scene.recognizers["door_open"] = dataclasses.replace(door, gate=gate)
    scene.recognizers["light_on"] = dataclasses.replace(scene.recognizers["light_on"],
                                                        version=1)
    assert scene.expected("a")["door_open"][0] != scene.expected("b")["door_open"][0]
    return scene


class Harness:
    def __init__(self, helper, scene, nodes):
        self.helper, self.scene, self.nodes = helper, scene, nodes
        self.publishers = {topic: helper.node.create_publisher(Image, topic, RELIABLE)
                           for topic in (TOPIC, FRONT, REAR)}
        self.aggregates = {node: helper.collect(DiagnosticArray, f"/{node}/states", RELIABLE)
                           for node in (SINGLE, MULTI)}
        self.diagnostics = helper.collect(DiagnosticArray, "/diagnostics", RELIABLE)
        self.received: dict[str, list] = {}
        self.second = 7000

    def listen(self, topic: str) -> list:
        if topic not in self.received:
            self.received[topic] = self.helper.collect(Bool, topic, LATCHED)
        return self.received[topic]

    def send(self, topic: str, key: str, node: str = SINGLE, camera: str | None = None
             ) -> DiagnosticArray:
        self.second += 1
        second = self.second
        self.publishers[topic].publish(image_message(self.scene.frames[key], seconds=second))

        def found():
            return next((array for array in list(self.aggregates[node])
                         if array.header.stamp.sec == second and (
                             camera is None or values_of(array.status[0])["camera"] == camera)),
                        None)
        return self.helper.wait_for(found, 20, what=f"~/states of frame {second} ({node})")


def status(array: DiagnosticArray, name: str):
    return next(item for item in array.status if item.name == name)


@pytest.fixture(scope="module")
def harness(ros_install, ros_env, ros_helper, tmp_path_factory):
    folder = tmp_path_factory.mktemp("view_gate_node")
    scene = gated_scene()
    recognizers = folder / "recognizers"
    recognizers.mkdir()
    for name in ("door_open", "light_on"):
        save_recognizer(scene.recognizers[name], recognizers / f"{name}.yaml")
    assert "version: 1" in (recognizers / "light_on.yaml").read_text()
    common = ["-p", f"recognizers:=['{recognizers}']",
              "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                           / "model_configs" / "tiny-random.json"),
              "-p", "device:=cpu", "-p", "image_reliability:=reliable"]
    nodes = {SINGLE: launch_node(ros_install, ros_env, folder, [
        *common, "-r", f"__node:={SINGLE}", "-p", f"image_topic:={TOPIC}"], label="single"),
        MULTI: launch_node(ros_install, ros_env, folder, [
            *common, "-r", f"__node:={MULTI}", "-p", "state_prefix:=/cams",
            "-p", f"image_topics:=['front:{FRONT}', 'rear:{REAR}']"], label="multi")}
    harness = Harness(ros_helper, scene, nodes)
    ros_helper.wait_for(
        lambda: all(harness.publishers[topic].get_subscription_count() >= 1
                    for topic in (TOPIC, FRONT, REAR))
        or not all(node.alive() for node in nodes.values()), 90, what="the nodes to subscribe")
    for node in nodes.values():
        assert node.alive(), node.output()
    yield harness
    for node in nodes.values():
        assert node.stop(signal.SIGTERM) == 0, node.output()[-3000:]
        assert "Traceback" not in node.output(), node.output()[-3000:]


def test_a_state_never_in_view_publishes_nothing_and_says_unknown(harness):
    door = harness.listen("/state/door_open")
    in_view = harness.listen("/state/door_open/in_view")
    light = harness.listen("/state/light_on")
    array = harness.send(TOPIC, "b")
    entry = values_of(status(array, "door_open"))
    assert status(array, "door_open").message == "unknown"
    assert entry["in_view"] == "false" and entry["in_view_age_s"] == "n/a"
    assert float(entry["gate_margin"]) < 0
    harness.helper.wait_for(lambda: in_view and in_view[-1].data is False, 10,
                            what="/state/door_open/in_view false")
    harness.helper.wait_for(lambda: light, 10, what="the gate-less light_on published")
    time.sleep(0.5)
    assert door == [], "a state never in view must publish nothing"
    assert values_of(status(array, "light_on"))["gate_margin"] == "n/a"


def test_out_of_view_the_state_holds_its_last_in_view_value_without_republishing(harness):
    door = harness.listen("/state/door_open")
    in_view = harness.listen("/state/door_open/in_view")
    light = harness.listen("/state/light_on")
    seen = harness.scene.expected("a")["door_open"][0]
    harness.send(TOPIC, "a")
    harness.helper.wait_for(lambda: door and door[-1].data is seen, 10,
                            what="the in-view door state")
    published = len(door)
    lights_before = len(light)
    for _ in range(3):
        array = harness.send(TOPIC, "b")
        entry = values_of(status(array, "door_open"))
        assert status(array, "door_open").message == ("true" if seen else "false")
        assert entry["raw_state"] == ("false" if seen else "true")
        assert entry["in_view"] == "false" and float(entry["in_view_age_s"]) > 0
    harness.helper.wait_for(lambda: in_view[-1].data is False, 10, what="in_view false")
    harness.helper.wait_for(lambda: len(light) >= lights_before + 3, 10,
                            what="light_on published on every frame, as without gates")
    time.sleep(0.3)
    assert len(door) == published, "held, not republished"
    # a late subscriber still gets the held (latched) value
    late = harness.helper.collect(Bool, "/state/door_open", LATCHED)
    harness.helper.wait_for(lambda: late, 10, what="the latched door state")
    assert late[-1].data is seen


def test_recognize_and_diagnostics_carry_in_view_and_its_age(harness):
    client = harness.helper.node.create_client(Trigger, f"/{SINGLE}/recognize")
    assert client.wait_for_service(timeout_sec=10)
    future = client.call_async(Trigger.Request())
    time.sleep(0.2)
    harness.send(TOPIC, "b")
    harness.helper.wait_for(future.done, 10, what="the ~/recognize answer")
    harness.helper.node.destroy_client(client)
    answer = answer_states(future.result().message)["states"]
    assert answer["door_open"]["in_view"] is False and answer["door_open"]["in_view_age_s"] > 0
    assert answer["door_open"]["state"] is harness.scene.expected("a")["door_open"][0]
    assert answer["light_on"]["in_view"] is True and answer["light_on"]["gate_margin"] is None

    def door_status():
        # /diagnostics comes once a second: wait for one made after the door was last seen
        for array in reversed(list(harness.diagnostics)):
            for item in array.status:
                if item.name == f"{SINGLE}: door_open" \
                        and values_of(item)["in_view_age_s"] != "n/a":
                    return item
        return None
    diagnosed = harness.helper.wait_for(door_status, 15, what="the door's /diagnostics status")
    assert values_of(diagnosed)["in_view"] == "false"
    assert float(values_of(diagnosed)["in_view_age_s"]) > 0
    assert diagnosed.message == ("true" if harness.scene.expected("a")["door_open"][0]
                                 else "false")


def test_back_in_view_the_state_is_decided_again_at_once(harness):
    door = harness.listen("/state/door_open")
    in_view = harness.listen("/state/door_open/in_view")
    array = harness.send(TOPIC, "a")
    assert values_of(status(array, "door_open"))["in_view"] == "true"
    assert float(values_of(status(array, "door_open"))["in_view_age_s"]) < 0.5   # this frame
    harness.helper.wait_for(lambda: in_view[-1].data is True, 10, what="in_view true")
    count = len(door)
    harness.send(TOPIC, "a")
    harness.helper.wait_for(lambda: len(door) > count, 10,
                            what="in view, the state published every frame")


def test_each_camera_is_gated_on_its_own_frames(harness):
    front_door = harness.listen("/cams/front/door_open")
    rear_door = harness.listen("/cams/rear/door_open")
    front_view = harness.listen("/cams/front/door_open/in_view")
    rear_view = harness.listen("/cams/rear/door_open/in_view")
    seen = harness.scene.expected("a")["door_open"][0]
    front = harness.send(FRONT, "a", node=MULTI, camera="front")
    rear = harness.send(REAR, "b", node=MULTI, camera="rear")
    assert values_of(status(front, "door_open"))["in_view"] == "true"
    assert values_of(status(rear, "door_open"))["in_view"] == "false"
    assert status(rear, "door_open").message == "unknown"
    harness.helper.wait_for(lambda: front_door and front_door[-1].data is seen, 10,
                            what="the front camera's door state")
    harness.helper.wait_for(lambda: front_view and front_view[-1].data is True
                            and rear_view and rear_view[-1].data is False, 10,
                            what="each camera's in_view")
    time.sleep(0.3)
    assert rear_door == [], "the rear camera never saw the door"
