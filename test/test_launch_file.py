"""The launch file composes: its arguments, the remapping and the parameters it hands over.

``launch`` and ``launch_ros`` are not on the package index, so this test runs the launch
file's Python against a minimal fake of the classes it uses (``LaunchDescription``,
``LaunchContext``, ``DeclareLaunchArgument``, ``OpaqueFunction``, ``launch_ros.actions.Node``
and ``get_package_share_directory``), installed in ``sys.modules`` for the import only. The
fakes record their arguments; they do not resolve substitutions or start processes.
"""

from __future__ import annotations

import importlib.util
import sys
import types
from pathlib import Path
from typing import Any

import pytest
import yaml

REPO = Path(__file__).resolve().parents[1]
LAUNCH_FILE = REPO / "launch" / "state_recognition.launch.py"
SHARE = "/opt/ros/jazzy/share/clip_state_recognition"


class Recorded:
    """A fake launch class: keeps its positional and keyword arguments."""

    def __init__(self, *args: Any, **kwargs: Any):
        self.args = args
        self.kwargs = kwargs


class FakeLaunchDescription(Recorded):
    @property
    def entities(self) -> list[Any]:
        return list(self.args[0])


class FakeContext:
    def __init__(self, launch_configurations: dict[str, str]):
        self.launch_configurations = launch_configurations


def fake_modules() -> dict[str, types.ModuleType]:
    launch = types.ModuleType("launch")
    launch.LaunchDescription = FakeLaunchDescription
    launch.LaunchContext = FakeContext
    actions = types.ModuleType("launch.actions")
    actions.DeclareLaunchArgument = type("DeclareLaunchArgument", (Recorded,), {})
    actions.OpaqueFunction = type("OpaqueFunction", (Recorded,), {})
    launch.actions = actions
    launch_ros = types.ModuleType("launch_ros")
    ros_actions = types.ModuleType("launch_ros.actions")
    ros_actions.Node = type("Node", (Recorded,), {})
    launch_ros.actions = ros_actions
    ament = types.ModuleType("ament_index_python")
    packages = types.ModuleType("ament_index_python.packages")
    packages.get_package_share_directory = lambda package: SHARE
    ament.packages = packages
    return {"launch": launch, "launch.actions": actions, "launch_ros": launch_ros,
            "launch_ros.actions": ros_actions, "ament_index_python": ament,
            "ament_index_python.packages": packages}


@pytest.fixture()
def launch_module(monkeypatch: pytest.MonkeyPatch) -> types.ModuleType:
    for name, module in fake_modules().items():
        monkeypatch.setitem(sys.modules, name, module)
    spec = importlib.util.spec_from_file_location("state_recognition_launch", LAUNCH_FILE)
    module = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(module)
    return module


def declared(description: FakeLaunchDescription) -> dict[str, str]:
    return {entity.args[0]: entity.kwargs["default_value"] for entity in description.entities
            if type(entity).__name__ == "DeclareLaunchArgument"}


def node_for(module: types.ModuleType, **given: str) -> Recorded:
    description = module.generate_launch_description()
    configurations = {**declared(description), **given}
    opaque = [entity for entity in description.entities
              if type(entity).__name__ == "OpaqueFunction"]
    assert len(opaque) == 1
    nodes = opaque[0].kwargs["function"](FakeContext(configurations))
    assert len(nodes) == 1
    return nodes[0]


def test_declares_namespace_image_params_file_and_autostart(launch_module):
    defaults = declared(launch_module.generate_launch_description())
    assert defaults == {
        "namespace": "",
        "image": "/head_camera/rgb/image_raw",
        "params_file": f"{SHARE}/config/state_recognition.yaml",
        "autostart": "",
    }


def test_image_is_remapped_onto_the_nodes_relative_input_topic(launch_module):
    node = node_for(launch_module, image="/fetch/head_camera/rgb/image_raw/compressed",
                    namespace="robot1")
    assert node.kwargs["remappings"] == [("image", "/fetch/head_camera/rgb/image_raw/compressed")]
    assert node.kwargs["namespace"] == "robot1"
    assert node.kwargs["package"] == "clip_state_recognition"
    assert node.kwargs["executable"] == "state_recognizer"


def test_only_the_params_file_is_handed_over_unless_autostart_is_given(launch_module):
    mine = "/home/robot/my_params.yaml"
    assert node_for(launch_module, params_file=mine).kwargs["parameters"] == [mine]
    assert node_for(launch_module, params_file=mine, autostart="False").kwargs[
        "parameters"] == [mine, {"autostart": False}]
    assert node_for(launch_module, autostart="true").kwargs["parameters"][1] == {
        "autostart": True}
    with pytest.raises(ValueError, match="autostart.*'maybe'"):
        node_for(launch_module, autostart="maybe")


def test_the_shipped_params_file_matches_under_any_namespace_and_uses_the_relative_topic():
    document = yaml.safe_load((REPO / "config" / "state_recognition.yaml").read_text())
    assert list(document) == ["/**"]
    parameters = document["/**"]["ros__parameters"]
    assert parameters["image_topic"] == "image"
    assert parameters["recognizers"] == ["recognizers/vit_b32"]
