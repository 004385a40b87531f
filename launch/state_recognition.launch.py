"""Run the state recognizer beside a patrol.

    ros2 launch clip_state_recognition state_recognition.launch.py \
        image_topic:=/head_camera/rgb/image_raw

Parameters come from ``config/state_recognition.yaml`` (or ``params_file:=...``); the image
topic argument overrides the file's.
"""

from __future__ import annotations

import os

from ament_index_python.packages import get_package_share_directory
from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration
from launch_ros.actions import Node


def generate_launch_description() -> LaunchDescription:
    """The state_recognizer node with the package's parameter file."""
    share = get_package_share_directory("clip_state_recognition")
    return LaunchDescription([
        DeclareLaunchArgument(
            "params_file", default_value=os.path.join(share, "config", "state_recognition.yaml"),
            description="Parameter file of the state_recognizer node"),
        DeclareLaunchArgument(
            "image_topic", default_value="/head_camera/rgb/image_raw",
            description="Camera topic (sensor_msgs/Image or CompressedImage)"),
        Node(
            package="clip_state_recognition", executable="state_recognizer",
            name="state_recognizer", output="screen",
            parameters=[LaunchConfiguration("params_file"),
                        {"image_topic": LaunchConfiguration("image_topic")}]),
    ])
