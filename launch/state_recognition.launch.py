"""Run the state recognizer beside a patrol, composable into a robot's bring-up.

    ros2 launch clip_state_recognition state_recognition.launch.py \
        namespace:=robot1 image:=/head_camera/rgb/image_raw params_file:=/path/to/my.yaml

Arguments:

* ``namespace``: the node's namespace ('' for none); its ``~/recognize``, diagnostics and
  relative names live under it.
* ``image``: the camera topic, remapped onto the node's relative input topic ``image``
  (``sensor_msgs/Image`` or ``CompressedImage``). A params file that sets ``image_topic`` to
  another name (an absolute one) keeps it: the remapping only renames ``image``.
* ``params_file``: the node's parameters (default: the package's
  ``config/state_recognition.yaml``, keyed ``/**:`` so it matches under any namespace).
* ``autostart``: handed to the node as its ``autostart`` parameter only when given
  (``true``/``false``); left out, the params file (or the node's default) decides.

Nothing else is set here, so a parameter in your params file is never overridden.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchContext, LaunchDescription
from launch.actions import DeclareLaunchArgument, OpaqueFunction
from launch_ros.actions import Node

PACKAGE = "clip_state_recognition"
DEFAULT_IMAGE = "/head_camera/rgb/image_raw"
INPUT_TOPIC = "image"
"""The node's relative input topic, which ``image`` is remapped onto."""
BOOLEANS = {"true": True, "false": False}


def state_recognizer(context: LaunchContext) -> list[Node]:
    """The node, built from the launch arguments' values in ``context``."""
    arguments = context.launch_configurations
    parameters: list[object] = [arguments["params_file"]]
    autostart = arguments.get("autostart", "").strip().lower()
    if autostart:
        if autostart not in BOOLEANS:
            raise ValueError(f"launch argument autostart: '{arguments['autostart']}' is not "
                             "true or false")
        parameters.append({"autostart": BOOLEANS[autostart]})
    return [Node(package=PACKAGE, executable="state_recognizer", name="state_recognizer",
                 namespace=arguments.get("namespace", ""), output="screen",
                 parameters=parameters,
                 remappings=[(INPUT_TOPIC, arguments["image"])])]


def generate_launch_description() -> LaunchDescription:
    """The launch arguments and the state_recognizer node."""
    share = get_package_share_directory(PACKAGE)
    return LaunchDescription([
        DeclareLaunchArgument(
            "namespace", default_value="",
            description="Namespace of the state_recognizer node ('' for none)"),
        DeclareLaunchArgument(
            "image", default_value=DEFAULT_IMAGE,
            description="Camera topic (sensor_msgs/Image or CompressedImage), remapped onto "
                        "the node's relative input topic 'image'"),
        DeclareLaunchArgument(
            "params_file", default_value=os.path.join(share, "config", "state_recognition.yaml"),
            description="Parameter file of the state_recognizer node"),
        DeclareLaunchArgument(
            "autostart", default_value="",
            description="true: configure and activate at start-up; false: wait for a lifecycle "
                        "manager; '' (default): as the params file says"),
        OpaqueFunction(function=state_recognizer),
    ])
