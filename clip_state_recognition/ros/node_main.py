"""The ``state_recognizer`` executable: run the node until Ctrl-C, SIGTERM or ``shutdown``
(exit status 0), or exit 2 with one fatal line when the node cannot start."""

from __future__ import annotations

import argparse
import sys
import time
from collections.abc import Sequence

import rclpy
from rclpy.exceptions import NameValidationException, ParameterException
from rclpy.executors import ExternalShutdownException, MultiThreadedExecutor
from rclpy.utilities import remove_ros_args

from clip_state_recognition.errors import ClipStateError
from clip_state_recognition.ros.state_recognizer_node import NODE_NAME, StateRecognizerNode

EXIT_STARTUP_FAILED = 2
SHUTDOWN_GRACE_S = 0.3


def spin_until_finished(node: StateRecognizerNode, executor: MultiThreadedExecutor) -> None:
    """Serve until the shutdown transition (then a moment more, so its answer goes out)."""
    executor.spin_until_future_complete(node.finished)
    if not node.finished.done():
        return
    deadline = time.monotonic() + SHUTDOWN_GRACE_S
    while rclpy.ok(context=node.context) and (left := deadline - time.monotonic()) > 0:
        executor.spin_once(timeout_sec=left)


def main(argv: Sequence[str] | None = None) -> int:
    """Run the node; the exit status."""
    arguments = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(
        prog=NODE_NAME, description="Publish robot states recognised by CLIP from a camera. "
        "A managed (lifecycle) node; with autostart (the default) it configures and "
        "activates itself. Configure with ROS parameters: --ros-args -r image:=/camera/topic "
        "-p recognizers:=[...]")
    parser.parse_args(remove_ros_args(args=arguments)[1:])
    rclpy.init(args=arguments)
    node: StateRecognizerNode | None = None
    status = 0
    try:
        node = StateRecognizerNode()
        if node.autostart:
            node.start()
        executor = MultiThreadedExecutor(num_threads=4)
        executor.add_node(node)
        spin_until_finished(node, executor)
    except (KeyboardInterrupt, ExternalShutdownException):
        status = 0
    except (ClipStateError, NameValidationException, ParameterException) as error:
        if rclpy.ok():
            rclpy.logging.get_logger(NODE_NAME).fatal(f"cannot start: {error}")
            status = EXIT_STARTUP_FAILED
    except Exception:
        if rclpy.ok():
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


if __name__ == "__main__":
    sys.exit(main())
