"""``clip-state replay BAG``: publish a bag's image topics over rclpy with the recorded timing
(``ros2 bag play`` where that is not installed); rclpy is imported only when it runs."""

from __future__ import annotations

import argparse

from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros.replay_options import DESCRIPTION, add_arguments


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``replay`` with the ``clip-state`` parser."""
    parser = subparsers.add_parser("replay", help="publish a bag's images over ROS 2",
                                   description=DESCRIPTION)
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace) -> int:
    """Replay the bag; returns the exit code (0, also after Ctrl-C)."""
    try:
        from clip_state_recognition.ros import replay_node
    except ImportError as err:
        raise ClipStateError(f"replay needs rclpy (ROS 2 Jazzy), which cannot be imported: "
                             f"{err}; source your ROS 2 set-up or install the ROS wheels "
                             "from requirements.txt") from err
    return replay_node.run(args)
