"""The bag replay's options and progress output, without ROS (``clip-state replay`` uses them)."""

from __future__ import annotations

import argparse
from dataclasses import dataclass
from pathlib import Path
from typing import Any

from clip_state_recognition.errors import ClipStateError

DESCRIPTION = ("Publish a bag's image topics (sensor_msgs/Image, CompressedImage) over ROS 2 "
               "with the recorded timing; a stand-in for 'ros2 bag play'. Remap a topic "
               "with '--ros-args -r /camera/image_raw:=/other'.")
RELIABILITY_NAMES = ("reliable", "best_effort")
PROGRESS_EVERY = 50


@dataclass(frozen=True)
class ReplayOptions:
    """How to replay a bag (the options of :func:`add_arguments`; ``topics`` empty: all,
    ``clock_hz`` 0: no ``/clock``, ``start_s``/``stop_s``: after the bag's first message)."""

    topics: tuple[str, ...] = ()
    rate: float = 1.0
    loop: bool = False
    clock_hz: float = 0.0
    reliability: str = "reliable"
    depth: int = 10
    wait_for_subscribers: int = 0
    wait_timeout_s: float = 30.0
    start_delay_s: float = 0.0
    start_s: float = 0.0
    stop_s: float | None = None


def check_options(options: ReplayOptions) -> None:
    """Reject options that cannot play with a :class:`ClipStateError` naming the option."""
    if not options.rate > 0:
        raise ClipStateError(f"--rate must be positive, got {options.rate}")
    if options.clock_hz < 0:
        raise ClipStateError(f"--clock must be a frequency >= 0, got {options.clock_hz}")
    if options.reliability not in RELIABILITY_NAMES:
        raise ClipStateError(f"--qos-reliability '{options.reliability}' is unknown; use "
                             f"{' or '.join(RELIABILITY_NAMES)}")
    if options.depth < 1:
        raise ClipStateError(f"--qos-depth must be at least 1, got {options.depth}")
    if options.start_s < 0:
        raise ClipStateError(f"--start must be >= 0 seconds, got {options.start_s}")
    if options.stop_s is not None and not options.stop_s > options.start_s:
        raise ClipStateError(f"--stop {options.stop_s:g} must be after --start "
                             f"{options.start_s:g} (seconds after the bag's first message)")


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
    parser.add_argument("--qos-reliability", choices=RELIABILITY_NAMES,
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
    parser.add_argument("--start", type=float, default=0.0, metavar="SECONDS",
                        help="replay from this many seconds after the bag's first message")
    parser.add_argument("--stop", type=float, default=None, metavar="SECONDS",
                        help="replay up to this many seconds after the bag's first message")
    parser.add_argument("--quiet", action="store_true", help="print only the summary")


def options_from_args(args: argparse.Namespace) -> ReplayOptions:
    """The :class:`ReplayOptions` of parsed :func:`add_arguments` options."""
    return ReplayOptions(
        topics=tuple(args.topic), rate=args.rate, loop=args.loop, clock_hz=args.clock,
        reliability=args.qos_reliability, depth=args.qos_depth,
        wait_for_subscribers=args.wait_for_subscribers, wait_timeout_s=args.wait_timeout,
        start_delay_s=args.start_delay, start_s=args.start, stop_s=args.stop)


class ReplayProgress:
    """Prints a replay's topics once it starts, a count (unless ``quiet``) and the summary."""

    def __init__(self, bag: Path, options: ReplayOptions, *, quiet: bool):
        self._bag = bag
        self._options = options
        self._quiet = quiet
        self.count = 0

    def on_start(self, replayer: Any) -> None:
        """The first line: which bag topic goes to which (remapped) topic."""
        topics = ", ".join(f"{source} -> {target}" if source != target else source
                           for source, target in replayer.published_topics.items())
        print(f"replaying {self._bag} at {self._options.rate:g}x on {topics}"
              f"{' (loop)' if self._options.loop else ''}", flush=True)

    def on_message(self, message: Any) -> None:
        """Count one published message; every :data:`PROGRESS_EVERY`, a line."""
        self.count += 1
        if not self._quiet and self.count % PROGRESS_EVERY == 0:
            print(f"  {self.count} messages", flush=True)

    @staticmethod
    def summary(*, published: int, loops: int, wall_s: float, interrupted: bool) -> None:
        """The last line: how many messages and loops in how long."""
        ending = "stopped" if interrupted else "done"
        print(f"{ending}: {published} messages, {loops} loop(s) in {wall_s:.1f} s", flush=True)
