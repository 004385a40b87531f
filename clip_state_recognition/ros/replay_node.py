"""Publish a bag's image topics over rclpy, timed as recorded (a ``ros2 bag play`` stand-in)."""

from __future__ import annotations

import argparse
import importlib
import sys
import time
from collections.abc import Callable, Iterator, Sequence
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import rclpy
from builtin_interfaces.msg import Time
from rclpy.duration import Duration
from rclpy.executors import ExternalShutdownException
from rclpy.node import Node
from rclpy.qos import QoSProfile, ReliabilityPolicy
from rclpy.utilities import remove_ros_args
from rosgraph_msgs.msg import Clock

from clip_state_recognition.bags.bag_files import (
    RawImageMessage, iter_raw_image_messages, missing_image_topic_error, read_bag_info)
from clip_state_recognition.errors import BagError, ClipStateError
from clip_state_recognition.ros.replay_options import (
    DESCRIPTION, ReplayOptions, ReplayProgress, add_arguments, check_options, options_from_args)

NODE_NAME = "bag_replayer"


@dataclass(frozen=True)
class ReplayStats:
    """What a replay did (``loops``: complete passes; ``interrupted``: Ctrl-C or shutdown)."""

    published: int
    loops: int
    wall_s: float
    interrupted: bool


def message_class(msgtype: str) -> Any:
    """The rclpy message class of a type name such as ``sensor_msgs/msg/Image``."""
    package, _, name = msgtype.partition("/msg/")
    try:
        return getattr(importlib.import_module(f"{package}.msg"), name)
    except (ImportError, AttributeError) as err:
        raise BagError(f"message type '{msgtype}' is not available in this ROS 2 "
                       "installation") from err


class BagReplayer(Node):
    """A node with one publisher per replayed image topic (``topics``: bag topic to type name)."""

    def __init__(self, topics: dict[str, str], options: ReplayOptions):
        super().__init__(NODE_NAME)
        self._replay_options = options
        qos = QoSProfile(depth=options.depth,
                         reliability=ReliabilityPolicy[options.reliability.upper()])
        self._image_publishers = {topic: self.create_publisher(message_class(msgtype), topic, qos)
                                  for topic, msgtype in topics.items()}
        # bag topic to the published (resolved, possibly remapped) topic name
        self.published_topics = {topic: publisher.topic_name
                                 for topic, publisher in self._image_publishers.items()}
        self._clock_publisher = (self.create_publisher(Clock, "/clock", 10)
                                 if options.clock_hz else None)

    def wait_for_subscribers(self) -> None:
        """Block until every image publisher has enough subscribers (or raise after the wait)."""
        wanted = self._replay_options.wait_for_subscribers
        deadline = time.monotonic() + self._replay_options.wait_timeout_s
        while wanted > 0:
            missing = [self.published_topics[topic]
                       for topic, publisher in self._image_publishers.items()
                       if publisher.get_subscription_count() < wanted]
            if not missing:
                return
            if time.monotonic() > deadline:
                raise ClipStateError(f"no {wanted} subscriber(s) on {', '.join(missing)} after "
                                     f"{self._replay_options.wait_timeout_s:.0f} s; is the node "
                                     "running and subscribed to that topic?")
            time.sleep(0.05)

    def publish_clock(self, bag_time_ns: int) -> None:
        """Publish ``/clock`` at a bag time (when enabled)."""
        if self._clock_publisher is not None:
            sec, nanosec = divmod(bag_time_ns, 1_000_000_000)
            self._clock_publisher.publish(Clock(clock=Time(sec=sec, nanosec=nanosec)))

    def publish(self, message: RawImageMessage) -> None:
        """Publish one serialised message on its (remapped) topic."""
        self._image_publishers[message.topic].publish(message.data)

    def flush(self, timeout_s: float = 2.0) -> None:
        """Wait (bounded) until reliable subscribers acknowledged what was published."""
        for publisher in self._image_publishers.values():
            publisher.wait_for_all_acked(Duration(seconds=timeout_s))


def _sleep_until(target: float, replayer: BagReplayer, *, bag_time: Callable[[float], int],
                 clock_period: float) -> None:
    while True:
        now = time.monotonic()
        if clock_period:
            replayer.publish_clock(bag_time(min(now, target)))
        if now >= target:
            return
        time.sleep(min(target - now, clock_period) if clock_period else target - now)
        if not rclpy.ok():
            raise ExternalShutdownException()


def play(replayer: BagReplayer, bag: Path, options: ReplayOptions, *,
         on_message: Callable[[RawImageMessage], None] | None = None) -> ReplayStats:
    """Play a bag through ``replayer`` with the recorded timing (Ctrl-C ends it early)."""
    info = read_bag_info(bag)
    total = sum(topic.count for topic in info.image_topics
                if not options.topics or topic.name in options.topics)
    period_ns = int((info.end_ns - 1 - info.start_ns) / (total - 1)) if total > 1 else 0
    clock_period = 1.0 / options.clock_hz if options.clock_hz else 0.0
    origin_ns = info.start_ns + int(options.start_s * 1e9)
    stop_ns = None if options.stop_s is None else info.start_ns + int(options.stop_s * 1e9)
    published = loops = 0
    started = time.monotonic()
    interrupted = False
    try:
        while True:
            loop_start = time.monotonic()

            def bag_time(now: float, origin: float = loop_start) -> int:
                return origin_ns + int((now - origin) * options.rate * 1e9)

            for message in _iter_messages(bag, options.topics, origin_ns, stop_ns):
                target = loop_start + (message.timestamp_ns - origin_ns) / 1e9 / options.rate
                _sleep_until(target, replayer, bag_time=bag_time, clock_period=clock_period)
                replayer.publish(message)
                published += 1
                if on_message is not None:
                    on_message(message)
            loops += 1
            if not options.loop:
                break
            _sleep_until(time.monotonic() + period_ns / 1e9 / options.rate, replayer,
                         bag_time=bag_time, clock_period=clock_period)
        replayer.flush()
    except (KeyboardInterrupt, ExternalShutdownException):
        interrupted = True
    return ReplayStats(published, loops, time.monotonic() - started, interrupted)


def _iter_messages(bag: Path, topics: Sequence[str], start_ns: int, stop_ns: int | None
                   ) -> Iterator[RawImageMessage]:
    wanted = set(topics)
    if len(wanted) == 1:
        yield from iter_raw_image_messages(bag, topic=next(iter(wanted)), start_ns=start_ns,
                                           stop_ns=stop_ns)
        return
    for message in iter_raw_image_messages(bag, start_ns=start_ns, stop_ns=stop_ns):
        if not wanted or message.topic in wanted:
            yield message


def replay_bag(bag: str | Path, options: ReplayOptions, *,
               ros_args: Sequence[str] | None = None,
               on_start: Callable[[BagReplayer], None] | None = None,
               on_message: Callable[[RawImageMessage], None] | None = None) -> ReplayStats:
    """Initialise rclpy (with ``ros_args``), replay a bag, shut down; ``on_start`` is called
    once subscribers are matched. Raises :class:`BagError` for a bad bag or missing topic."""
    check_options(options)
    path = Path(bag)
    info = read_bag_info(path)
    topics = {topic.name: topic.msgtype for topic in info.image_topics
              if not options.topics or topic.name in options.topics}
    if not topics or len(topics) < len(set(options.topics)):
        raise missing_image_topic_error(path, info.topics, wanted=options.topics)
    rclpy.init(args=list(ros_args) if ros_args else None)
    replayer = None
    try:
        replayer = BagReplayer(topics, options)
        try:
            replayer.wait_for_subscribers()
            if options.start_delay_s:
                time.sleep(options.start_delay_s)
        except (KeyboardInterrupt, ExternalShutdownException):
            return ReplayStats(0, 0, 0.0, True)
        if on_start is not None:
            on_start(replayer)
        return play(replayer, path, options, on_message=on_message)
    finally:
        if replayer is not None:
            replayer.destroy_node()
        rclpy.try_shutdown()


def run(args: argparse.Namespace, *, ros_args: Sequence[str] | None = None) -> int:
    """Replay the bag the parsed options name, printing progress; returns 0 (also on Ctrl-C)."""
    options = options_from_args(args)
    progress = ReplayProgress(args.bag, options, quiet=args.quiet)
    stats = replay_bag(args.bag, options, ros_args=ros_args or sys.argv,
                       on_start=progress.on_start, on_message=progress.on_message)
    progress.summary(**asdict(stats))
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """``python -m clip_state_recognition.ros.replay_node BAG [options]``."""
    arguments = list(sys.argv if argv is None else argv)
    parser = argparse.ArgumentParser(prog="replay_node", description=DESCRIPTION)
    add_arguments(parser)
    args = parser.parse_args(remove_ros_args(arguments)[1:])
    try:
        return run(args, ros_args=arguments)
    except ClipStateError as error:
        print(f"replay_node: error: {error}", file=sys.stderr)
        return 2


if __name__ == "__main__":
    sys.exit(main())
