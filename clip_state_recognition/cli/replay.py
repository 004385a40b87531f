"""``clip-state replay BAG``: publish a bag's image topics over rclpy with the recorded timing.

A stand-in for ``ros2 bag play`` where the ROS 2 command line is not installed. rclpy is
imported only when the command runs, so ``clip-state`` works without ROS.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence
from pathlib import Path

from clip_state_recognition.errors import ClipStateError

DESCRIPTION = ("Publish a bag's image topics (sensor_msgs/Image, CompressedImage) over ROS 2 "
               "with the recorded timing; a stand-in for 'ros2 bag play'. Remap a topic "
               "with '--ros-args -r /camera/image_raw:=/other'.")


def add_arguments(parser: argparse.ArgumentParser) -> None:
    """Add the replay options to ``parser``."""
    parser.add_argument("bag", type=Path, help="rosbag2 folder (or .mcap / .db3 file)")
    parser.add_argument("--topic", action="append", default=[], metavar="TOPIC",
                        help="replay only this image topic (repeatable; default: all)")
    parser.add_argument("--rate", type=float, default=1.0,
                        help="playback speed factor (default 1.0)")
    parser.add_argument("--loop", action="store_true", help="start again at the end")
    parser.add_argument("--clock", type=float, nargs="?", const=40.0, default=0.0,
                        metavar="HZ", help="publish /clock with bag time (default 40 Hz when "
                        "given without a value)")
    parser.add_argument("--qos-reliability", choices=("reliable", "best_effort"),
                        default="reliable", help="image publisher reliability (default "
                        "reliable, which best-effort subscribers also receive)")
    parser.add_argument("--qos-depth", type=int, default=10,
                        help="image publisher history depth (default 10)")
    parser.add_argument("--wait-for-subscribers", type=int, default=0, metavar="N",
                        help="wait until every image topic has N subscribers before playing")
    parser.add_argument("--wait-timeout", type=float, default=30.0, metavar="SECONDS",
                        help="how long --wait-for-subscribers waits (default 30)")
    parser.add_argument("--start-delay", type=float, default=0.0, metavar="SECONDS",
                        help="pause before the first message")
    parser.add_argument("--quiet", action="store_true", help="print only the summary")


def register(subparsers: argparse._SubParsersAction) -> argparse.ArgumentParser:
    """Register ``replay`` with the ``clip-state`` parser."""
    parser = subparsers.add_parser("replay", help="publish a bag's images over ROS 2",
                                   description=DESCRIPTION)
    add_arguments(parser)
    return parser


def run(args: argparse.Namespace, *, ros_args: Sequence[str] | None = None) -> int:
    """Replay the bag; returns the exit code (0, also after Ctrl-C)."""
    try:
        from clip_state_recognition.ros import replay_node
    except ImportError as err:
        raise ClipStateError(f"replay needs rclpy (ROS 2 Jazzy), which cannot be imported: "
                             f"{err}; source your ROS 2 set-up or install the ROS wheels "
                             "from requirements.txt") from err
    options = replay_node.ReplayOptions(
        topics=tuple(args.topic), rate=args.rate, loop=args.loop, clock_hz=args.clock,
        reliability=args.qos_reliability, depth=args.qos_depth,
        wait_for_subscribers=args.wait_for_subscribers, wait_timeout_s=args.wait_timeout,
        start_delay_s=args.start_delay)
    quiet = args.quiet

    def on_start(replayer: replay_node.BagReplayer) -> None:
        topics = ", ".join(f"{source} -> {target}" if source != target else source
                           for source, target in replayer.published_topics.items())
        print(f"replaying {args.bag} at {options.rate:g}x on {topics}"
              f"{' (loop)' if options.loop else ''}", flush=True)

    count = 0

    def on_message(message: replay_node.RawImageMessage) -> None:
        nonlocal count
        count += 1
        if not quiet and count % 50 == 0:
            print(f"  {count} messages", flush=True)

    stats = replay_node.replay_bag(args.bag, options, ros_args=ros_args or sys.argv,
                                   on_start=on_start, on_message=on_message)
    ending = "stopped" if stats.interrupted else "done"
    print(f"{ending}: {stats.published} messages, {stats.loops} loop(s) in {stats.wall_s:.1f} s",
          flush=True)
    return 0
