"""The managed node over real DDS: the standard lifecycle services drive it through its states.

The node starts with ``autostart:=false`` (unconfigured), its relative ``image`` topic
remapped, and is walked through configure -> activate -> deactivate -> activate -> cleanup
-> shutdown with ``~/change_state``; ``~/get_state`` says where it is. States are published
only while active, ``~/recognize`` is refused otherwise, and while inactive the process
uses next to no CPU although frames keep streaming.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

from diagnostic_msgs.msg import DiagnosticArray
from lifecycle_msgs.msg import Transition
from lifecycle_msgs.srv import ChangeState, GetState
from sensor_msgs.msg import Image
from std_msgs.msg import Bool
from std_srvs.srv import Trigger

from ros_support import LATCHED, RELIABLE, build_scene, frame, image_message, values_of

NODE = "/state_recognizer"
TOPIC = "/lifecycle_camera/rgb/image_raw"
INACTIVE_CPU_LIMIT = 0.05
"""Of one core, while inactive with 640x480 frames at 10 Hz on its topic (a generous bound)."""


def process_cpu_seconds(pid: int) -> float:
    """User plus system CPU time of a process so far (``/proc/<pid>/stat``)."""
    fields = Path(f"/proc/{pid}/stat").read_text().rsplit(")", 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf("SC_CLK_TCK")


class Camera:
    """Publishes one 640x480 frame at 10 Hz from a thread, with a fresh stamp each time."""

    def __init__(self, publisher, image: Image):
        self._publisher = publisher
        self._image = image
        self._stop = threading.Event()
        self.sent = 0
        self._thread = threading.Thread(target=self._run, daemon=True)

    def _run(self) -> None:
        started = time.monotonic()
        while not self._stop.is_set():
            self.sent += 1
            self._image.header.stamp.sec = 900000 + self.sent
            self._publisher.publish(self._image)
            self._stop.wait(max(0.0, started + self.sent * 0.1 - time.monotonic()))

    def __enter__(self) -> Camera:
        self._thread.start()
        return self

    def __exit__(self, *exc) -> None:
        self._stop.set()
        self._thread.join()


def test_the_node_walks_through_its_lifecycle(start_node, ros_install, ros_helper, tmp_path,
                                              record_property):
    scene = build_scene()
    recognizers = scene.write(tmp_path / "recognizers")
    node = start_node([
        "-r", f"image:={TOPIC}", "-p", "autostart:=false",
        "-p", f"recognizers:=['{recognizers}']",
        "-p", "model_config:=" + str(ros_install.site_packages / "clip_state_recognition"
                                     / "model_configs" / "tiny-random.json"),
        "-p", "device:=cpu", "-p", "recognize_timeout_s:=2"])
    helper = ros_helper
    aggregates = helper.collect(DiagnosticArray, f"{NODE}/states", RELIABLE)
    diagnostics = helper.collect(DiagnosticArray, "/diagnostics", RELIABLE)
    publisher = helper.node.create_publisher(Image, TOPIC, RELIABLE)

    def state() -> str:
        return helper.call(GetState, f"{NODE}/get_state", GetState.Request()).current_state.label

    def change(transition: int) -> bool:
        request = ChangeState.Request(transition=Transition(id=transition))
        return helper.call(ChangeState, f"{NODE}/change_state", request, timeout=90).success

    def recognize() -> Trigger.Response:
        return helper.call(Trigger, f"{NODE}/recognize", Trigger.Request())

    def send(key: str, second: int) -> DiagnosticArray:
        publisher.publish(image_message(scene.frames[key], seconds=second))
        return helper.wait_for(lambda: next((array for array in list(aggregates)
                                             if array.header.stamp.sec == second), None),
                               20, what=f"the aggregate of the frame stamped {second}")

    def door_state(array: DiagnosticArray) -> str:
        return next(status.message for status in array.status if status.name == "door_open")

    def expected_door(key: str) -> str:
        return "true" if scene.expected(key)["door_open"][0] else "false"

    assert state() == "unconfigured", node.output()[-3000:]
    refused = recognize()
    assert not refused.success
    assert f"{NODE} is unconfigured" in refused.message and "configure" in refused.message
    model = helper.wait_for(lambda: next((status for array in list(diagnostics)
                                          for status in array.status
                                          if status.name == "state_recognizer: model"), None),
                            10, what="the model status while unconfigured")
    assert model.message == "unconfigured: no model loaded"

    assert change(Transition.TRANSITION_CONFIGURE), node.output()[-3000:]
    assert state() == "inactive"
    assert "loading model tiny-random" in node.output()
    refused = recognize()
    assert not refused.success and f"{NODE} is inactive" in refused.message
    assert f"ros2 lifecycle set {NODE} activate" in refused.message
    time.sleep(1.0)
    assert publisher.get_subscription_count() == 0, "subscribed the camera while inactive"

    assert change(Transition.TRANSITION_ACTIVATE)
    assert state() == "active"
    helper.wait_for(lambda: publisher.get_subscription_count() > 0, 20,
                    what="the node to subscribe the camera")
    assert door_state(send("a", 100)) == expected_door("a")
    latched = helper.collect(Bool, "/state/door_open", LATCHED)
    helper.wait_for(lambda: latched, 10, what="the latched door state")

    busy_before = process_cpu_seconds(node.process.pid)
    with Camera(publisher, image_message(frame(7, 480, 640), seconds=0)):
        time.sleep(3.0)
        active_cpu = (process_cpu_seconds(node.process.pid) - busy_before) / 3.0

        assert change(Transition.TRANSITION_DEACTIVATE)
        assert state() == "inactive"
        time.sleep(1.0)  # the last frame in flight is done
        count = len(aggregates)
        idle_before, started = process_cpu_seconds(node.process.pid), time.monotonic()
        time.sleep(4.0)
        inactive_cpu = (process_cpu_seconds(node.process.pid) - idle_before) / (
            time.monotonic() - started)
        assert len(aggregates) == count, "states published while inactive"
    record_property("cpu_share_active", round(active_cpu, 4))
    record_property("cpu_share_inactive", round(inactive_cpu, 4))
    assert inactive_cpu < INACTIVE_CPU_LIMIT, (
        f"inactive node used {inactive_cpu:.1%} of a core (active: {active_cpu:.1%})")
    late = helper.collect(Bool, "/state/door_open", LATCHED)
    assert helper.wait_for(lambda: late, 10, what="the latched state while inactive")[0].data \
        is scene.expected("a")["door_open"][0]
    refused = recognize()
    assert not refused.success and "activate" in refused.message
    inactive = helper.wait_for(lambda: next((
        status for array in list(diagnostics)[-3:] for status in array.status
        if status.name == "state_recognizer: input"
        and values_of(status)["lifecycle_state"] == "inactive"), None), 10,
        what="the input status while inactive")
    assert inactive.message.startswith(f"inactive: not taking frames from {TOPIC}")

    assert change(Transition.TRANSITION_ACTIVATE)
    helper.wait_for(lambda: publisher.get_subscription_count() > 0, 20,
                    what="the node to subscribe the camera again")
    assert door_state(send("b", 200)) == expected_door("b")

    assert change(Transition.TRANSITION_DEACTIVATE)
    assert change(Transition.TRANSITION_CLEANUP)
    assert state() == "unconfigured"
    assert "unconfigured: model freed" in node.output()
    assert not recognize().success
    assert change(Transition.TRANSITION_UNCONFIGURED_SHUTDOWN)
    assert node.wait_exit(20) == 0
    output = node.output()
    assert "Traceback" not in output and "cannot start" not in output, output[-3000:]


def test_a_configure_that_fails_leaves_the_node_unconfigured_and_serving(
        start_node, ros_install, ros_helper, tmp_path):
    missing = tmp_path / "no_such_model.json"
    node = start_node(["-p", "autostart:=false", "-p", f"model_config:={missing}",
                       "-p", "device:=cpu"])
    request = ChangeState.Request(transition=Transition(id=Transition.TRANSITION_CONFIGURE))
    response = ros_helper.call(ChangeState, f"{NODE}/change_state", request, timeout=90)
    assert not response.success
    state = ros_helper.call(GetState, f"{NODE}/get_state", GetState.Request())
    assert state.current_state.label == "unconfigured"
    assert node.alive()
    failed = [line for line in node.output().splitlines() if "configure failed" in line]
    assert len(failed) == 1 and str(missing) in failed[0], node.output()[-3000:]
